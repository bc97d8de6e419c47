"""Sphinx configuration of the tscontrol documentation.

Build (warnings are errors; the output folder is yours to choose, outside the tree):

    python -m pip install -r docs/requirements.txt
    python -m sphinx -W --keep-going -b html docs <output folder>
"""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # the package of this checkout, not another installed copy
os.environ.setdefault("MPLBACKEND", "Agg")

import tscontrol  # noqa: E402

project = "tscontrol"
author = "tscontrol contributors"
release = version = tscontrol.__version__
copyright = "tscontrol contributors"  # noqa: A001

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "gallery_src/README.txt", "**.ipynb_checkpoints"]
myst_heading_anchors = 3
numpydoc_show_class_members = False
numpydoc_validation_checks = set()
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "undoc-members": False}
suppress_warnings = ["myst.header"]

sphinx_gallery_conf = {
    "examples_dirs": "gallery_src",  # small scripts that run the paper's figures from examples/
    "gallery_dirs": "gallery",  # generated at build time (gitignored)
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
}

html_theme = "alabaster"
html_static_path = []
