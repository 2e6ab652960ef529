"""Writing a simulated dataset: scans, GPS files, campaign table, calibration, world.json.

Scans and GPS files go through the writers of the dataset layout the configuration
names (:mod:`vinelpr.datasets.layouts`). Every file is written atomically.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from vinelpr.datasets.calibration import write_calibration_yaml
from vinelpr.datasets.campaigns import write_campaigns_yaml
from vinelpr.datasets.layouts import GpsFixes, RunId, get_layout
from vinelpr.datasets.layouts import Layout as DatasetLayout
from vinelpr.errors import DatasetError
from vinelpr.sim.config import SimConfig
from vinelpr.sim.gps import SiteFrame
from vinelpr.sim.layout import Layout
from vinelpr.sim.phenology import phenology_for_date
from vinelpr.sim.plan import RunPlan, sensor_mount
from vinelpr.utils import atomic_write_text

__all__ = [
    "WORLD_FILE",
    "WORLD_FORMAT",
    "common_extrinsics",
    "layout_root",
    "write_campaign_table",
    "write_extrinsics",
    "write_run_gps",
    "write_scan_file",
    "write_world_json",
]

WORLD_FILE = "world.json"
WORLD_FORMAT = "vinelpr-sim-world"
WORLD_VERSION = 1


def dataset_layout(cfg: SimConfig) -> DatasetLayout:
    """The dataset layout the simulation writes."""
    return get_layout(cfg.layout)


def layout_root(cfg: SimConfig, root: Path) -> Path:
    """The folder that holds the runs: ``<root>/vmd`` or ``<root>/blt``."""
    return dataset_layout(cfg).base(root)


def _run_id(layout: DatasetLayout, site: str, folder: str) -> RunId:
    run = layout.parse_run(site, folder)
    if run is None:
        raise DatasetError(f"{folder!r} is not a run folder name of the {layout.title} layout")
    return run


def write_scan_file(
    cfg: SimConfig, root: Path, site: str, folder: str, sensor: str, stamp: int, points: np.ndarray
) -> Path:
    """Write one scan where the dataset layout expects it."""
    layout = dataset_layout(cfg)
    run = _run_id(layout, site, folder)
    return layout.write_scan(root, run, sensor, stamp, points, cfg.scan_format)


def write_run_gps(cfg: SimConfig, root: Path, plan: RunPlan, frame: SiteFrame) -> Path:
    """The run's GPS file (latitude/longitude converted from UTM, like a receiver)."""
    gps = plan.gps
    lat, lon = frame.to_latlon(gps.measured[:, :2])
    var_h = gps.sigma_h**2
    var_v = (gps.sigma_h * cfg.gps.sigma_vertical_ratio) ** 2
    fixes = GpsFixes(
        timestamps=plan.start_ns + np.round(gps.time * 1e9).astype(np.int64),
        latitude=lat,
        longitude=lon,
        altitude=cfg.gps.altitude_m + gps.measured[:, 2],
        status=gps.status,
        covariance=np.stack([var_h, var_h, var_v], 1),
    )
    layout = dataset_layout(cfg)
    return layout.write_gps(root, _run_id(layout, plan.site, plan.folder), fixes)


def write_campaign_table(cfg: SimConfig, root: Path, plans: list[RunPlan]) -> Path:
    """``campaigns.yaml``: TEMPO-VINE campaign indices, or BLT session names."""
    layout = dataset_layout(cfg)
    table: dict[str, tuple[str, str]] = {}
    for plan in plans:
        stage = plan.campaign.stage or phenology_for_date(plan.campaign.date).stage
        key = layout.campaign_key(_run_id(layout, plan.site, plan.folder))
        table[key] = (plan.campaign.date, stage)
    return write_campaigns_yaml(root, table)


def common_frame(cfg: SimConfig) -> str:
    """The common frame of the calibration: livox when present, else the first sensor."""
    names = [s.name for s in cfg.sensors]
    return "livox" if "livox" in names else names[0]


def common_extrinsics(cfg: SimConfig) -> dict[str, np.ndarray]:
    """True ``T_common_<sensor>`` of every sensor (maps sensor points into the common frame)."""
    mounts = {s.name: sensor_mount(s) for s in cfg.sensors}
    base_to_common = np.linalg.inv(mounts[common_frame(cfg)])
    out = {}
    for name, mount in mounts.items():
        t = base_to_common @ mount
        u, _, vt = np.linalg.svd(t[:3, :3])  # re-orthonormalise the product
        t[:3, :3] = u @ vt
        out[name] = t
    return out


def write_extrinsics(cfg: SimConfig, root: Path) -> Path:
    """``calibration.yaml`` with the true extrinsics."""
    return write_calibration_yaml(root, common_extrinsics(cfg), common_frame=common_frame(cfg))


def _arr(a: np.ndarray, digits: int = 4) -> list[Any]:
    return np.round(np.asarray(a, dtype=np.float64), digits).tolist()


def world_description(
    cfg: SimConfig, layout: Layout, plans: list[RunPlan], frame: SiteFrame, counts: dict[str, int]
) -> dict[str, Any]:
    """Everything needed to understand (and reproduce) the dataset, as plain JSON data."""
    blocks = {}
    for name, block in layout.blocks().items():
        blocks[name] = {
            "kind": block.kind,
            "row_x": _arr(block.row_x),
            "row_y0": _arr(block.row_y0),
            "row_y1": _arr(block.row_y1),
            "corridor_x": _arr(block.corridor_x),
            "posts": int(block.post_xy.shape[0]),
            "vines": int(block.vine_xy.shape[0]),
            "missing_vines": int((~block.vine_alive).sum()),
        }
    lm = layout.landmarks
    landmarks = [
        {"kind": k, "centre": _arr(c, 2), "size": _arr(s, 2), "yaw": round(float(y), 4)}
        for k, c, s, y in zip(lm.box_kind, lm.box_centre, lm.box_size, lm.box_yaw, strict=True)
    ]
    landmarks += [{"kind": "tree", "centre": _arr(xy, 2)} for xy in lm.tree_xy]
    if lm.fence_xy.shape[0]:
        landmarks.append(
            {"kind": "fence", "from": _arr(lm.fence_xy[0], 2), "to": _arr(lm.fence_xy[-1], 2)}
        )
    runs = []
    for plan in plans:
        runs.append(
            {
                "campaign": plan.campaign.id,
                "site": plan.site,
                "block": plan.block,
                "run": plan.kind,
                "folder": plan.folder,
                "start_ns": plan.start_ns,
                "duration_s": round(plan.trajectory.duration, 3),
                "length_m": round(plan.trajectory.length, 3),
                "closed": plan.trajectory.closed,
                "legs": [[leg.corridor, leg.direction] for leg in plan.trajectory.legs],
                "gps_float_fraction": round(float((plan.gps.status == 5).mean()), 4),
                "scans": {f.sensor: int(f.frame_index.size) for f in plan.frames},
            }
        )
    campaigns = {}
    for c in cfg.campaigns:
        p = phenology_for_date(c.date, c.stage)
        campaigns[c.id] = {
            "date": c.date,
            "stage": p.stage,
            "runs": list(c.runs),
            "phenology": {
                k: round(v, 5) if isinstance(v, float) else v
                for k, v in p.__dict__.items()
                if k not in ("date", "stage")
            },
        }
    return {
        "format": WORLD_FORMAT,
        "version": WORLD_VERSION,
        "config": cfg.model_dump(mode="json"),
        "seeds": {
            "root": cfg.seed,
            "streams": (
                "SeedSequence(root, spawn_key=crc32 of each key): layout/<part>, "
                "foliage/<campaign>/<block>, grass/<campaign>, "
                "trajectory/<campaign>/<block>/<run>, "
                "gps/<campaign>/<block>/<run>, noise/<campaign>/<block>/<run>/<sensor>/<frame>"
            ),
        },
        "frames": {
            "site": "x across rows, y along rows, z up; origin at the first row's south end",
            "utm_origin": {
                "easting": round(frame.origin_easting, 3),
                "northing": round(frame.origin_northing, 3),
                "zone": frame.zone,
            },
            "heading_deg": cfg.heading_deg,
            "sensor": "x forward, y left, z up; azimuth clockwise from +x",
        },
        "extrinsics_base_sensor": {s.name: _arr(sensor_mount(s), 6) for s in cfg.sensors},
        "blocks": blocks,
        "landmarks": landmarks,
        "campaigns": campaigns,
        "runs": runs,
        "scan_files": dict(sorted(counts.items())),
    }


def write_world_json(
    cfg: SimConfig,
    root: Path,
    layout: Layout,
    plans: list[RunPlan],
    frame: SiteFrame,
    counts: dict[str, int],
) -> Path:
    """``world.json``: configuration, seeds, layout summary, runs (no timings: reproducible)."""
    data = world_description(cfg, layout, plans, frame, counts)
    return atomic_write_text(os.fspath(root / WORLD_FILE), json.dumps(data, indent=1) + "\n")
