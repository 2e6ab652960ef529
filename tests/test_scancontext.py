"""Scan Context: binning, distance against a loop reference, yaw search, retrieval."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vinelpr.errors import ConfigError, VinelprError
from vinelpr.io import read_cloud
from vinelpr.models import ScanContext, ScanContextConfig, describe_manifest

REAL = Path(__file__).resolve().parent / "data" / "real"


def rotate_z(points: np.ndarray, degrees: float) -> np.ndarray:
    t = np.deg2rad(degrees)
    rot = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    out = np.array(points, dtype=np.float64)
    out[:, :3] = out[:, :3] @ rot.T
    return out


def scene(seed: int, n_objects: int = 60) -> np.ndarray:
    """Ground plus vertical posts/bushes of random height at random places (metric)."""
    rng = np.random.default_rng(seed)
    ground = np.column_stack(
        [rng.uniform(-50, 50, 4000), rng.uniform(-50, 50, 4000), np.full(4000, -1.9)]
    )
    centres = rng.uniform(-45, 45, (n_objects, 2))
    heights = rng.uniform(0.0, 4.0, n_objects)
    per = 40
    xy = np.repeat(centres, per, 0) + rng.normal(0, 0.4, (n_objects * per, 2))
    z = -1.9 + rng.uniform(0, 1, n_objects * per) * np.repeat(heights, per)
    return np.vstack([ground, np.column_stack([xy, z])])


def loop_shift_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Direct transcription of the definition with explicit loops (slow reference)."""
    sectors = a.shape[1]
    out = np.zeros(sectors)
    for s in range(sectors):
        rolled = np.roll(b, s, axis=1)
        sims = []
        for j in range(sectors):
            u, v = a[:, j], rolled[:, j]
            if np.linalg.norm(u) > 0 and np.linalg.norm(v) > 0:
                sims.append(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)))
        out[s] = 1.0 - (np.mean(sims) if sims else 0.0)
    return out


@pytest.fixture(scope="module")
def sc() -> ScanContext:
    return ScanContext()


def test_binning_hand_example() -> None:
    sc = ScanContext(downsample=0.0)
    points = np.array(
        [
            [1.0, 0.0, 0.5, 9.0],  # r=1 -> ring 0; azimuth 0 -> +pi -> sector 30; 2.5
            [1.5, 0.1, -0.5, 9.0],  # same bin, lower: the max stays 2.5
            [0.0, 79.0, 1.0, 9.0],  # ring 19; azimuth pi/2 -> 1.5 pi -> sector 45; 3.0
            [-10.0, -0.01, 0.0, 9.0],  # r=10 -> ring 2; azimuth ~ -pi -> sector 0; 2.0
            [81.0, 0.0, 5.0, 9.0],  # beyond 80 m: ignored
            [np.nan, 0.0, 0.0, 9.0],  # non-finite: ignored
        ]
    )
    desc = sc.describe(points)
    expected = np.zeros((20, 60), dtype=np.float32)
    expected[0, 30] = 2.5
    expected[19, 45] = 3.0
    expected[2, 0] = 2.0
    assert desc.dtype == np.float32
    np.testing.assert_allclose(desc, expected, atol=1e-6)
    np.testing.assert_allclose(sc.ring_key(desc)[[0, 2, 19]], [1 / 60] * 3)
    assert sc.ring_key(desc).sum() == pytest.approx(3 / 60)
    np.testing.assert_allclose(sc.sector_key(desc)[30], 2.5 / 20)


def test_empty_cloud_gives_zeros(sc: ScanContext) -> None:
    assert not sc.describe(np.zeros((0, 3))).any()
    with pytest.raises(VinelprError):
        sc.describe(np.zeros((5, 2)))


def test_config_errors() -> None:
    with pytest.raises(ConfigError):
        ScanContext(num_ringz=10)
    with pytest.raises(ConfigError):
        ScanContext(num_sectors=0)
    with pytest.raises(ConfigError):
        ScanContext(ScanContextConfig(), num_rings=4)


def test_shift_distances_match_loop_reference(sc: ScanContext) -> None:
    a = sc.describe(scene(1)).astype(np.float64)
    b = sc.describe(scene(2)).astype(np.float64)
    b[:, :7] = 0.0  # some empty columns on one side only
    np.testing.assert_allclose(sc.shift_distances(a, b), loop_shift_distances(a, b), atol=1e-9)
    sub = np.array([3, 17, 59])
    np.testing.assert_allclose(
        sc.shift_distances(a, b, sub), loop_shift_distances(a, b)[sub], atol=1e-9
    )


def test_rotation_gives_small_distance_and_the_yaw(sc: ScanContext) -> None:
    cloud = scene(3)
    a = sc.describe(cloud)
    other = sc.distance(sc.describe(scene(4)), a, search="full")
    assert other > 0.3
    for yaw in (30.0, -72.0, 150.0):  # whole sectors (6 deg): the bins line up again
        b = sc.describe(rotate_z(cloud, yaw))
        for search in ("full", "fast"):
            match = sc.align(b, a, search=search)
            assert match.distance < 0.05, (yaw, search, match)
            assert match.yaw_deg == pytest.approx(yaw), (yaw, search, match)
            assert match.shift == round(yaw / 6.0) % 60
    # half a sector off: the shift is one of the two neighbours, the distance stays well
    # below that of another place
    b = sc.describe(rotate_z(cloud, 147.0))
    for search in ("full", "fast"):
        match = sc.align(b, a, search=search)
        assert match.shift in (24, 25)
        assert match.distance < other / 2


def test_real_frame_rotated_vs_other_place(sc: ScanContext) -> None:
    vlp = read_cloud(REAL / "vlp16_revolution.csv")
    ouster = read_cloud(REAL / "os1_64_frame.csv")
    a = sc.describe(vlp)
    b = sc.describe(rotate_z(vlp, 48.0))
    full = sc.align(b, a, search="full")
    fast = sc.align(b, a, search="fast")
    assert full.distance < 0.1 and full.shift == 8
    assert (fast.shift, fast.distance) == (full.shift, pytest.approx(full.distance))
    assert sc.distance(sc.describe(ouster), a, search="full") > 3 * full.distance


def test_pair_distances_broadcast_like_single_calls(sc: ScanContext) -> None:
    descs = np.stack([sc.describe(scene(s)) for s in range(5, 9)])
    dist, shift = sc.pair_distances(descs[:, None], descs[None, :], search="full")
    assert dist.shape == shift.shape == (4, 4)
    for i in range(4):
        for j in range(4):
            match = sc.align(descs[i], descs[j], search="full")
            assert dist[i, j] == pytest.approx(match.distance)
    np.testing.assert_allclose(np.diag(dist), 0.0, atol=1e-9)


def test_database_finds_rotated_scans_and_matches_brute_force(sc: ScanContext) -> None:
    clouds = [scene(s) for s in range(10, 18)]
    db = sc.build_database(sc.describe_clouds(clouds))
    assert len(db) == 8
    rng = np.random.default_rng(0)
    queries = [rotate_z(c, rng.uniform(-180, 180)) for c in clouds]
    qd = sc.describe_clouds(queries)
    result = db.query(qd, k=3, search="full")
    np.testing.assert_array_equal(result.indices[:, 0], np.arange(8))
    # 8 scans < 10 candidates: the shortlist is the whole database, so the ranking is
    # the brute-force ranking
    brute, _ = sc.pair_distances(qd[:, None], db.descriptors[None], search="full")
    np.testing.assert_array_equal(result.indices, np.argsort(brute, axis=1)[:, :3])
    np.testing.assert_allclose(result.distances, np.sort(brute, axis=1)[:, :3], atol=1e-9)
    with pytest.raises(VinelprError):
        db.query(qd, k=11)


def test_describe_manifest_through_the_common_interface(sc: ScanContext, tmp_path: Path) -> None:
    from vinelpr.datasets.manifest import Manifest
    from vinelpr.io import write_cloud

    paths = []
    for i in range(3):
        path = tmp_path / f"{i}.npz"
        write_cloud(path, scene(20 + i).astype(np.float32))
        paths.append(str(path))
    n = len(paths)
    manifest = Manifest(
        dataset=["generic"] * n, site=[""] * n, campaign=[""] * n, date=[""] * n,
        stage=[""] * n, run=["seq"] * n, sensor=["fused"] * n, timestamp=np.arange(n),
        path=paths, easting=np.zeros(n), northing=np.zeros(n), zone=[""] * n,
        gps_status=np.zeros(n, dtype=np.int64),
    )  # fmt: skip
    descs = describe_manifest(sc, manifest)
    assert descs.shape == (3, 20, 60)
    np.testing.assert_allclose(descs[1], sc.describe(read_cloud(paths[1])))
    result = sc.build_database(descs).query(descs, k=1)
    np.testing.assert_array_equal(result.indices[:, 0], [0, 1, 2])


def test_cached_preprocessing_gives_the_same_descriptor(sc: ScanContext) -> None:
    from vinelpr.preprocess.backbone import preprocess_cloud

    frame = read_cloud(REAL / "vlp16_revolution.csv")
    cfg = sc.input_config()
    assert (cfg.kind, cfg.cloud.max_range, cfg.downsample) == ("scancontext", 80.0, 0.5)
    pre = preprocess_cloud(frame, cfg)
    np.testing.assert_allclose(sc.describe(pre.points), sc.describe(frame), atol=1e-5)
