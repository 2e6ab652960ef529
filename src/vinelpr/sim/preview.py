"""``preview.png``: a top view of the world, the trajectories and one fused-looking scan."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vinelpr.sim.config import SimConfig
from vinelpr.sim.layout import Layout
from vinelpr.sim.plan import RunPlan, sensor_mount
from vinelpr.sim.renderer import FrameRenderer
from vinelpr.sim.trajectory import pose_matrices
from vinelpr.utils import atomic_path

__all__ = ["PREVIEW_FILE", "scan_in_site_frame", "write_preview"]

PREVIEW_FILE = "preview.png"


def scan_in_site_frame(
    points: np.ndarray, time: np.ndarray, plan: RunPlan, start_s: float, mount: np.ndarray
) -> np.ndarray:
    """Sensor-frame points (N, >=3) of a frame -> site frame, undoing the motion per point."""
    xyz, rpy = plan.trajectory.pose(start_s + time)
    R = pose_matrices(rpy)
    in_base = points[:, :3] @ mount[:3, :3].T + mount[:3, 3]
    return xyz + np.einsum("nij,nj->ni", R, in_base)


def _middle_in_row(plan: RunPlan) -> float:
    """Run time half-way along the middle corridor of the run."""
    traj = plan.trajectory
    if not traj.legs:
        return 0.5 * traj.duration
    corridor = traj.legs[len(traj.legs) // 2].corridor
    inside = traj.time[traj.segment == corridor]
    return float(np.median(inside)) if inside.size else 0.5 * traj.duration


def write_preview(cfg: SimConfig, root: Path, layout: Layout, plans: list[RunPlan]) -> Path:
    """Draw the preview of a simulation into ``root/preview.png`` and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    fig, ax = plt.subplots(figsize=(10, 10), dpi=110)
    for block in layout.blocks().values():
        for x, a, b in zip(block.row_x, block.row_y0, block.row_y1, strict=True):
            ax.plot([x, x], [a, b], color="#3a7d2c", lw=1.2, zorder=2)
        ax.scatter(*block.post_xy.T, s=3, color="#6b4f2a", zorder=3)
    lm = layout.landmarks
    for centre, size, yaw, kind in zip(
        lm.box_centre, lm.box_size, lm.box_yaw, lm.box_kind, strict=True
    ):
        c, s = np.cos(yaw), np.sin(yaw)
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * size[:2] / 2
        xy = corners @ np.array([[c, s], [-s, c]]) + centre[:2]
        ax.add_patch(Polygon(xy, closed=True, color="#888888", alpha=0.8, zorder=2))
        ax.text(*centre[:2], kind, fontsize=7, ha="center", va="center", zorder=5)
    for (x, y), radii in zip(lm.tree_xy, lm.tree_crown_radii, strict=True):
        ax.add_patch(Circle((x, y), radii[0], color="#2e8b57", alpha=0.5, zorder=2))
    if lm.fence_xy.shape[0]:
        ax.plot(*lm.fence_xy.T, color="#555555", lw=1, ls="--", zorder=2)

    first = plans[0].campaign.id
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, plan in enumerate(p for p in plans if p.campaign.id == first):
        xy = plan.trajectory.xyz[:, :2]
        ax.plot(*xy.T, lw=1.0, color=colours[k % len(colours)], label=f"{plan.folder}", zorder=4)

    # one fused scan: every sensor's frame nearest the middle of the first run, inside a row
    plan = plans[0]
    renderer = FrameRenderer(cfg)
    target = _middle_in_row(plan)
    clouds = []
    for frames in plan.frames:
        pick = int(np.argmin(np.abs(frames.start_s - target)))
        start = float(frames.start_s[pick])
        scan = renderer.render_frame(
            plan.campaign.id,
            plan.block,
            plan.kind,
            frames.sensor,
            int(frames.frame_index[pick]),
            start,
        )
        mount = sensor_mount(next(s for s in cfg.sensors if s.name == frames.sensor))
        clouds.append(scan_in_site_frame(scan.points, scan.time, plan, start, mount))
    cloud = np.concatenate(clouds)
    order = np.argsort(cloud[:, 2])
    sc = ax.scatter(
        cloud[order, 0], cloud[order, 1], c=cloud[order, 2], s=0.3, cmap="viridis", zorder=6
    )
    fig.colorbar(sc, ax=ax, shrink=0.6, label="height of the fused scan (m)")
    ax.set_aspect("equal")
    ax.set_xlabel("x across rows (m)")
    ax.set_ylabel("y along rows (m)")
    ax.set_title(f"{cfg.name}: campaign {first}, {len(plans)} runs in all")
    ax.legend(loc="upper right", fontsize=7)
    path = root / PREVIEW_FILE
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)
    return path
