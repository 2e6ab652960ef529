"""A gallery of simulated scans: each sensor at each stage of the paper, from one pose in a row.

:func:`gallery_scans` renders one frame of every sensor (VLP-16, Mid-360,
OS1-16 on their default mounts) for one campaign per stage (early growth,
flowering, pre-harvest) from the same pose, half-way along a corridor of run1:
the scans differ only by the season. :func:`render_sensor_gallery` draws each
as a small PNG, ``<model>_<stage>.png``: a top view and a side view of the scan
in the robot's frame, coloured by what each point hit.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinelpr.sim.config import SimConfig
from vinelpr.sim.plan import FRAME_PERIOD_S, sensor_mount
from vinelpr.sim.presets import get_preset, with_selection
from vinelpr.sim.renderer import FrameRenderer
from vinelpr.sim.scan import ScanPoints, material_names, render_scan
from vinelpr.sim.seeding import rng_for
from vinelpr.sim.sensors import sensor_model
from vinelpr.sim.trajectory import BASE_HEIGHT_M
from vinelpr.utils import atomic_path

__all__ = [
    "GALLERY_SENSORS",
    "GALLERY_STAGES",
    "GalleryScan",
    "gallery_scans",
    "render_sensor_gallery",
]

#: Campaign of the default table shown for each stage.
GALLERY_STAGES: dict[str, str] = {
    "02": "early_growth",
    "05": "flowering",
    "08": "pre_harvest",
}
#: Sensors (names of the default mounts) and their display names.
GALLERY_SENSORS: dict[str, str] = {"velodyne": "VLP-16", "livox": "Mid-360", "ouster": "OS1-16"}

# point classes drawn in the pictures: (label, colour, materials)
_CLASSES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("ground", "#b89b72", ("ground",)),
    ("grass", "#9acd32", ("grass",)),
    ("canopy", "#1b7a2e", ("leaf", "bunch")),
    ("trellis", "#7a4a1e", ("post", "end_post", "trunk", "cordon")),
    ("wire", "#d62728", ("wire",)),
    ("other", "#4a6fa5", ()),
)
_TOP_HALF_LENGTH_M = 15.0
_TOP_HALF_WIDTH_M = 6.0
_SIDE_HEIGHT_M = (-0.2, 3.0)


@dataclass(frozen=True)
class GalleryScan:
    """One rendered frame of the gallery, with its points in the robot base frame."""

    sensor: str  # sensor name (velodyne, livox, ouster)
    model: str  # vlp16, mid360, os1_16
    campaign: str
    stage: str
    scan: ScanPoints
    base_points: np.ndarray  # (N, 3) x forward, y left, z up, origin on the ground

    @property
    def file_name(self) -> str:
        return f"{self.model}_{self.stage}.png"


def _gallery_config(preset: str, seed: int) -> SimConfig:
    return with_selection(
        get_preset(preset, seed), campaigns=list(GALLERY_STAGES), sensors=list(GALLERY_SENSORS)
    )


def gallery_scans(preset: str = "tempo-vine", seed: int = 0) -> list[GalleryScan]:
    """One frame of each sensor at each gallery stage, all from one pose inside a row."""
    cfg = _gallery_config(preset, seed)
    renderer = FrameRenderer(cfg)
    last = list(GALLERY_STAGES)[-1]
    # the same run for every stage: the permanent layout is shared, so only the season differs
    trajectory = renderer.trajectory(last, "vineyard", "run1")
    corridor = trajectory.legs[len(trajectory.legs) // 2].corridor
    start = float(np.median(trajectory.time[trajectory.segment == corridor]))
    frame = round(start / FRAME_PERIOD_S)
    out = []
    for campaign, stage in GALLERY_STAGES.items():
        scene = renderer.scene(campaign)
        for mount in cfg.sensors:
            model = sensor_model(mount.model)
            base = sensor_mount(mount)
            scan = render_scan(
                scene,
                model,
                model.pattern(frame),
                base,
                trajectory,
                start,
                rng_for(cfg.seed, "gallery", mount.name, frame),
            )
            xyz = scan.points[:, :3].astype(np.float64) @ base[:3, :3].T + base[:3, 3]
            xyz[:, 2] += BASE_HEIGHT_M
            out.append(GalleryScan(mount.name, mount.model, campaign, stage, scan, xyz))
    return out


def _classes(scan: ScanPoints) -> np.ndarray:
    """Index into ``_CLASSES`` of every point."""
    names = material_names(scan.label)
    index = np.full(names.shape, len(_CLASSES) - 1)
    for k, (_, _, materials) in enumerate(_CLASSES[:-1]):
        index[np.isin(names, materials)] = k
    return index


def _draw(item: GalleryScan, path: Path, dpi: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    xyz = item.base_points
    cls = _classes(item.scan)
    colours = np.array([c for _, c, _ in _CLASSES])
    near = (np.abs(xyz[:, 0]) < _TOP_HALF_LENGTH_M) & (np.abs(xyz[:, 1]) < _TOP_HALF_WIDTH_M)
    ratio = (2 * _TOP_HALF_WIDTH_M, _SIDE_HEIGHT_M[1] - _SIDE_HEIGHT_M[0])
    fig, (top, side) = plt.subplots(
        2, 1, figsize=(6.4, 4.4), dpi=dpi, sharex=True, gridspec_kw={"height_ratios": ratio}
    )
    top.scatter(xyz[near, 0], xyz[near, 1], c=colours[cls[near]], s=1.2, linewidths=0)
    top.set_ylim(-_TOP_HALF_WIDTH_M, _TOP_HALF_WIDTH_M)
    top.set_ylabel("y left (m)")
    top.set_title(
        f"{GALLERY_SENSORS[item.sensor]}, {item.stage.replace('_', ' ')} "
        f"(campaign {item.campaign}): {len(item.scan):,} points; top and side view",
        fontsize=9,
    )
    # side view: the corridor and the two rows beside it
    band = near & (np.abs(xyz[:, 1]) < 1.6)
    side.scatter(xyz[band, 0], xyz[band, 2], c=colours[cls[band]], s=1.2, linewidths=0)
    side.set_ylim(*_SIDE_HEIGHT_M)
    side.set_xlim(-_TOP_HALF_LENGTH_M, _TOP_HALF_LENGTH_M)
    side.set_xlabel("x forward along the row (m)")
    side.set_ylabel("z (m)")
    for ax in (top, side):
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        ax.xaxis.label.set_size(8)
        ax.yaxis.label.set_size(8)
    handles = [Line2D([], [], ls="", marker="o", ms=4, color=c, label=n) for n, c, _ in _CLASSES]
    fig.legend(handles=handles, loc="lower center", ncol=len(_CLASSES), fontsize=7, frameon=False)
    fig.subplots_adjust(left=0.09, right=0.99, top=0.93, bottom=0.17, hspace=0.25)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return path


def render_sensor_gallery(
    out_dir: str | os.PathLike[str],
    seed: int = 0,
    preset: str = "tempo-vine",
    dpi: int = 80,
) -> list[Path]:
    """Write ``<model>_<stage>.png`` for every gallery sensor and stage into ``out_dir``.

    Each picture shows one scan from the same pose half-way along a row of the
    ``preset``'s vineyard (top view and side view, robot frame). Returns the paths.
    """
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    return [_draw(item, folder / item.file_name, dpi) for item in gallery_scans(preset, seed)]
