"""vinelpr.sim: a procedural trellis vineyard across the seasons, LiDAR sensor models, writers.

The simulator writes datasets in the TEMPO-VINE (or BLT) export layout that the
dataset loaders read like real recordings::

    from vinelpr.sim import simulate
    result = simulate(preset="demo", seed=0, out="data/sim-demo", workers=2)

Modules: ``config`` (typed configuration), ``presets``, ``phenology`` (season
parameters), ``layout`` (permanent structure), ``foliage`` and ``world`` (the
surfaces of one campaign), ``raycast`` (Embree and a numpy oracle), ``sensors``
(VLP-16, Mid-360, OS1-16), ``trajectory``, ``gps``, ``scan`` (rendering a
frame), ``plan``, ``output`` / ``blt`` (writers), ``pipeline``, ``preview`` and
``preview_gallery`` (pictures of each sensor at each stage).
"""

from __future__ import annotations

from vinelpr.sim.config import CampaignConfig, SensorConfig, SimConfig
from vinelpr.sim.pipeline import SimResult, simulate
from vinelpr.sim.presets import PRESETS, get_preset

__all__ = [
    "PRESETS",
    "CampaignConfig",
    "SensorConfig",
    "SimConfig",
    "SimResult",
    "get_preset",
    "simulate",
]
