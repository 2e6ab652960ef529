"""The sensor gallery: one scan per sensor and stage from one pose, drawn as small PNGs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vinelpr.sim.preview_gallery import (
    GALLERY_SENSORS,
    GALLERY_STAGES,
    gallery_scans,
    render_sensor_gallery,
)
from vinelpr.sim.scan import label_of


def test_gallery_scans_share_one_pose_and_sit_on_the_ground() -> None:
    items = gallery_scans(preset="tiny", seed=0)
    assert {(i.sensor, i.stage) for i in items} == {
        (s, t) for s in GALLERY_SENSORS for t in GALLERY_STAGES.values()
    }
    assert len(items) == len(GALLERY_SENSORS) * len(GALLERY_STAGES)
    for item in items:
        ground = item.base_points[item.scan.label == label_of("ground")]
        assert ground.shape[0] > 50
        # robot frame with its origin on the ground: ground returns near z = 0
        # (within the gentle slope and undulation over the scan)
        assert abs(float(np.median(ground[:, 2]))) < 0.15
    # the same pose in every stage: the permanent trellis (posts, trunks) lands where it did
    trellis = [label_of(n) for n in ("post", "end_post", "trunk")]
    for sensor in GALLERY_SENSORS:
        early, late = (
            i.base_points[np.isin(i.scan.label, trellis)]
            for i in items
            if i.sensor == sensor and i.stage in ("early_growth", "pre_harvest")
        )
        assert early.shape[0] > 20 and late.shape[0] > 20
        gap = np.linalg.norm(late[:, None, :] - early[None, :, :], axis=2).min(axis=1)
        assert np.median(gap) < 0.05


def test_render_sensor_gallery_writes_small_pngs(tmp_path: Path) -> None:
    paths = render_sensor_gallery(tmp_path / "gallery", seed=0, preset="tiny", dpi=50)
    names = {p.name for p in paths}
    assert names == {
        f"{model}_{stage}.png"
        for model in ("vlp16", "mid360", "os1_16")
        for stage in GALLERY_STAGES.values()
    }
    for path in paths:
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert 5_000 < len(data) < 150_000
