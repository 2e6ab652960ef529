"""End to end: simulate, determinism across worker counts, and loading the output."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from vinelpr.datasets import load_dataset, read_calibration_yaml, read_campaigns_yaml
from vinelpr.errors import ConfigError
from vinelpr.geometry import check_rigid_transform
from vinelpr.io import latlon_to_utm, read_cloud
from vinelpr.sim import SimConfig, get_preset, simulate
from vinelpr.sim.gps import SiteFrame
from vinelpr.sim.layout import build_layout
from vinelpr.sim.plan import plan_runs, sensor_mount
from vinelpr.sim.presets import with_selection


def _small(seed: int = 0, scans: int = 2) -> SimConfig:
    cfg = with_selection(get_preset("tiny", seed), campaigns=["08"])
    trajectory = cfg.trajectory.model_copy(update={"max_scans_per_run": scans})
    return cfg.model_copy(update={"trajectory": trajectory})


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sim") / "one"
    simulate(_small(), out=root, progress=False)
    return root


def test_same_seed_gives_identical_files_whatever_the_worker_count(
    sim_dir: Path, tmp_path: Path
) -> None:
    parallel = simulate(_small(), out=tmp_path / "parallel", workers=2, progress=False)
    assert parallel.workers == 2
    # the workers' CPU accounting comes back and is summed
    assert parallel.timings["render_cpu_s"] > 0 and parallel.timings["write_cpu_s"] > 0
    assert "ms/scan" in str(parallel)
    reference = _files(sim_dir)
    assert len([k for k in reference if "pointcloud" in k]) == parallel.n_scans == 12
    assert _files(tmp_path / "parallel") == reference
    other = simulate(_small(seed=1, scans=1), out=tmp_path / "other", progress=False)
    changed = _files(tmp_path / "other")
    assert other.n_scans == 6
    assert changed["vmd/vineyard/run1_08_v/gps.csv"] != reference["vmd/vineyard/run1_08_v/gps.csv"]
    first = {k: v for k, v in reference.items() if "pointcloud" in k}
    assert not set(first.values()) & {v for k, v in changed.items() if "pointcloud" in k}


def test_output_loads_with_the_dataset_loader(sim_dir: Path) -> None:
    manifest = load_dataset(sim_dir)
    world = json.loads((sim_dir / "world.json").read_text())
    assert len(manifest) == sum(world["scan_files"].values())
    assert set(np.asarray(manifest["sensor"]).tolist()) == {"livox", "velodyne"}
    assert set(np.asarray(manifest["run"]).tolist()) == {"run1", "run2", "run3"}
    assert set(np.asarray(manifest["stage"]).tolist()) == {"pre_harvest"}
    assert set(np.asarray(manifest["zone"]).tolist()) == {"32N"}
    assert set(np.asarray(manifest["gps_status"]).tolist()) <= {4, 5}
    table = read_campaigns_yaml(sim_dir / "campaigns.yaml")
    assert table["08"].date == "2025-08-20" and table["08"].stage == "pre_harvest"
    cloud = read_cloud(Path(str(manifest["path"][0])), strict=True)
    assert cloud.shape[1] == 4 and cloud.shape[0] > 1000
    assert cloud[:, 3].min() >= 0 and cloud[:, 3].max() <= 255
    assert SimConfig.model_validate(world["config"]) == _small()


def test_gps_files_hold_the_receiver_track_as_latitude_longitude(sim_dir: Path) -> None:
    cfg = _small()
    plans = plan_runs(cfg, build_layout(cfg))
    frame = SiteFrame.from_latlon(cfg.origin_lat, cfg.origin_lon, cfg.heading_deg)
    plan = plans[0]
    gps_file = sim_dir / "vmd" / plan.site / plan.folder / "gps.csv"
    data = np.genfromtxt(gps_file, delimiter=",", names=True, dtype=None)
    assert data.dtype.names == ("timestamp", "latitude", "longitude", "altitude", "status")
    e, n, zone = latlon_to_utm(data["latitude"], data["longitude"])
    assert zone == "32N"
    e_true, n_true = frame.to_utm(plan.gps.measured[:, :2])
    assert np.abs(e - e_true).max() < 1e-3 and np.abs(n - n_true).max() < 1e-3
    np.testing.assert_array_equal(data["status"], plan.gps.status)
    # scans are matched to fixes within a frame period, and scan positions are near the truth
    manifest = load_dataset(sim_dir)
    sel = np.asarray(manifest["run"]) == plan.kind
    stamps = np.asarray(manifest["timestamp"])[sel]
    assert np.all(np.isin(stamps, [s for f in plan.frames for s in f.timestamp_ns.tolist()]))
    xyz, _ = plan.trajectory.pose((stamps - plan.start_ns) / 1e9)
    e_pose, n_pose = frame.to_utm(xyz[:, :2])
    offset = np.hypot(
        np.asarray(manifest["easting"])[sel] - e_pose,
        np.asarray(manifest["northing"])[sel] - n_pose,
    )
    assert np.median(offset) < 0.15


def test_calibration_holds_the_true_rigid_extrinsics(sim_dir: Path) -> None:
    cfg = _small()
    extrinsics = read_calibration_yaml(sim_dir)
    assert set(extrinsics) == {"livox", "velodyne"}
    np.testing.assert_allclose(extrinsics["livox"], np.eye(4), atol=1e-12)
    mounts = {s.name: sensor_mount(s) for s in cfg.sensors}
    expected = np.linalg.inv(mounts["livox"]) @ mounts["velodyne"]
    np.testing.assert_allclose(extrinsics["velodyne"], expected, atol=1e-9)
    check_rigid_transform(extrinsics["velodyne"], tol=1e-9)
    # a tilted Velodyne above and behind the Livox
    assert expected[2, 3] > 0.2 and expected[0, 3] < 0
    assert not np.allclose(expected[:3, :3], np.eye(3))


def test_blt_preset_writes_the_blt_layout(tmp_path: Path) -> None:
    cfg = with_selection(get_preset("blt"), campaigns=["04"])
    cfg = cfg.model_copy(
        update={"trajectory": cfg.trajectory.model_copy(update={"max_scans_per_run": 4})}
    )
    result = simulate(cfg, out=tmp_path / "blt", progress=False, preview=True)
    session = tmp_path / "blt" / "blt" / "ktima_gerovassiliou" / "2022-07-27-08-15-00" / "robot0"
    assert len(list((session / "lidar_3d" / "data").glob("*.npz"))) == 4 == result.n_scans
    header = (session / "gps0" / "data.csv").read_text().splitlines()[0]
    assert header.split(",") == [
        "#timestamp [ns]", "latitude", "longitude", "altitude",
        "covariance_d1", "covariance_d2", "covariance_d3", "status",
    ]  # fmt: skip
    manifest = load_dataset(tmp_path / "blt")
    assert set(np.asarray(manifest["sensor"]).tolist()) == {"ouster"}
    assert set(np.asarray(manifest["stage"]).tolist()) == {"pre_harvest"}
    assert set(np.asarray(manifest["zone"]).tolist()) == {"34N"}
    assert read_calibration_yaml(tmp_path / "blt").keys() == {"ouster"}
    assert result.files["preview"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_output_folder_rules(tmp_path: Path, sim_dir: Path) -> None:
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not empty"):
        simulate(_small(), out=busy, progress=False)
    assert (busy / "notes.txt").read_text() == "mine"
    # an earlier simulation is replaced, stale scans included
    redo = tmp_path / "redo"
    shutil.copytree(sim_dir, redo)
    stale = next((redo / "vmd").rglob("*.csv")).with_name("1.csv")
    stale.write_text("x,y,z,intensity\n")
    simulate(_small(), out=redo, progress=False)
    assert not stale.exists()
    assert _files(redo) == _files(sim_dir)
    with pytest.raises(ConfigError, match="workers"):
        simulate(_small(), out=tmp_path / "w", workers=0)


def test_presets_are_typed_and_sized_as_documented() -> None:
    tiny, demo, full, blt = (get_preset(n) for n in ("tiny", "demo", "tempo-vine", "blt"))
    assert 3 <= tiny.block.n_rows - 1 <= 4 and tiny.block.row_length_m[1] <= 35
    assert {c.stage for c in demo.campaigns} >= {"early_growth", "flowering", "pre_harvest"}
    assert {r for c in demo.campaigns for r in c.runs} == {"run1", "run2", "run3"}
    assert full.block.n_rows - 1 >= 10 and full.block.row_length_m[0] >= 99
    assert [c.id for c in full.campaigns] == [f"{i:02d}" for i in range(1, 11)]
    assert full.pergola is not None
    assert blt.layout == "blt" and blt.block.n_rows == 5
    assert [s.model for s in blt.sensors] == ["os1_16"] and blt.sensors[0].xyz_m[2] == 1.0
    assert all(c.runs == ("loop",) for c in blt.campaigns)
    with pytest.raises(ConfigError, match="unknown simulator preset"):
        get_preset("huge")
    with pytest.raises(ConfigError, match="not in preset"):
        with_selection(tiny, campaigns=["42"])
    picked = with_selection(tiny, campaigns=["1", "10"])
    assert [(c.id, c.stage, "run3" in c.runs) for c in picked.campaigns] == [
        ("01", "early_growth", False),
        ("10", "post_harvest", True),
    ]
    with pytest.raises(ConfigError, match="unknown sensor"):
        with_selection(tiny, sensors=["radar"])
    three = with_selection(tiny, sensors=["livox", "velodyne", "ouster"])
    assert [s.model for s in three.sensors] == ["mid360", "vlp16", "os1_16"]
    with pytest.raises(ConfigError, match="one LiDAR"):
        with_selection(blt, sensors=["ouster", "livox"])
    with pytest.raises(ValueError, match="extra"):
        SimConfig.model_validate({**tiny.model_dump(), "colour": "green"})
