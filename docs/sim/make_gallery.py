"""Regenerate the simulator gallery: ``docs/sim/<model>_<stage>.png``.

One scan of each sensor (VLP-16, Mid-360, OS1-16) at each stage of the paper
(early growth, flowering, pre-harvest) from the same pose inside a row of the
``tempo-vine`` preset vineyard, seed 0::

    .venv/bin/python docs/sim/make_gallery.py
"""

from __future__ import annotations

from pathlib import Path

from vinelpr.sim.preview_gallery import render_sensor_gallery

if __name__ == "__main__":
    for path in render_sensor_gallery(Path(__file__).resolve().parent, seed=0):
        print(f"{path.name}: {path.stat().st_size / 1024:.0f} KB")
