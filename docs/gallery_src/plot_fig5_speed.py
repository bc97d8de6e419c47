"""
Fig. 5: speed start-up, reversal and load impact
================================================

The speed PI gives the SQTOC its torsional-torque reference on the drive.
The script is ``examples/fig5_speed.py``; it runs when the documentation is built.
"""

import runpy
import tempfile
from pathlib import Path

import matplotlib.image as mpimg
import matplotlib.pyplot as plt

import tscontrol

example = Path(tscontrol.__file__).resolve().parents[1] / "examples" / "fig5_speed.py"
mod = runpy.run_path(str(example), run_name="gallery")
with tempfile.TemporaryDirectory() as tmp:
    png = Path(tmp) / "fig5_speed.png"
    mod["main"]([str(png)])
    plt.close("all")
    img = mpimg.imread(png)
fig, ax = plt.subplots(figsize=(img.shape[1] / 100, img.shape[0] / 100), dpi=100)
ax.imshow(img)
ax.set_axis_off()
fig.subplots_adjust(0, 0, 1, 1)
