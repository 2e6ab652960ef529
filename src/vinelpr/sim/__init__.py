"""vinelpr.sim: a procedural trellis vineyard across the seasons, LiDAR sensor models, writers.

The simulator writes datasets in the TEMPO-VINE (or BLT) export layout that the
dataset loaders read like real recordings::

    from vinelpr.sim import simulate
    result = simulate(preset="demo", seed=0, out="data/sim-demo", workers=2)

Modules: ``config`` (typed configuration), ``presets``, ``phenology`` (season
parameters), ``layout`` (permanent structure), ``foliage`` and ``world`` (the
surfaces of one campaign), ``raycast`` (Embree and a numpy oracle), ``sensors``
(VLP-16, Mid-360, OS1-16), ``trajectory``, ``gps``, ``scan`` (rendering a
frame), ``plan``, ``output`` (writes through the dataset layouts), ``renderer`` (frames of one
configuration), ``pipeline``, ``preview`` and ``preview_gallery`` (pictures of each
sensor at each stage).

Submodules import each other, never this package. ``simulate`` and ``SimResult`` are
loaded from :mod:`vinelpr.sim.pipeline` on first use, so importing the configuration
or the presets does not load the renderer and the writers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from vinelpr.sim.config import CampaignConfig, SensorConfig, SimConfig
from vinelpr.sim.presets import PRESETS, get_preset

if TYPE_CHECKING:
    from vinelpr.sim.pipeline import SimResult, simulate

__all__ = [
    "PRESETS",
    "CampaignConfig",
    "SensorConfig",
    "SimConfig",
    "SimResult",
    "get_preset",
    "simulate",
]


def __getattr__(name: str) -> Any:
    if name in ("SimResult", "simulate"):
        from vinelpr.sim import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
