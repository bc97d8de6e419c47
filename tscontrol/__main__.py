import sys

from tscontrol.cli import main

sys.exit(main())
