"""
Fig. 2: a time-optimal transfer (STPM)
======================================

The STPM optimum of the abstract two-mass system from a displaced, oscillating state to
the steady state of a -6 Nm reference, with the x0 limit, the x1x2 and x2x3 planes and the
phases e / r / c / ss.
The script is ``examples/fig2_stpm.py``; it runs when the documentation is built.
"""

import runpy
import tempfile
from pathlib import Path

import matplotlib.image as mpimg
import matplotlib.pyplot as plt

import tscontrol

example = Path(tscontrol.__file__).resolve().parents[1] / "examples" / "fig2_stpm.py"
mod = runpy.run_path(str(example), run_name="gallery")
with tempfile.TemporaryDirectory() as tmp:
    png = Path(tmp) / "fig2_stpm.png"
    mod["main"](["--out", str(png)])
    plt.close("all")
    img = mpimg.imread(png)
fig, ax = plt.subplots(figsize=(img.shape[1] / 100, img.shape[0] / 100), dpi=100)
ax.imshow(img)
ax.set_axis_off()
fig.subplots_adjust(0, 0, 1, 1)
