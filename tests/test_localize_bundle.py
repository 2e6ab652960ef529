"""Map bundles: write/read round trip, checks against corrupt files, info, the Localizer
on an in-memory map compared with a brute-force search."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from vinelpr.errors import BundleError, VinelprError
from vinelpr.localize import (
    LocalizeError,
    Localizer,
    MapBundle,
    MapDatabase,
    read_bundle,
    read_map_info,
    write_bundle,
)
from vinelpr.localize.bundle import DATABASE, MANIFEST, MODEL
from vinelpr.models import ModelDescriber, build_model
from vinelpr.rerank import RerankHead

TINY = {
    "stem_channels": 4,
    "encoder_channels": [4, 8, 8, 8],
    "decoder_channels": 8,
    "descriptor_dim": 8,
}


def _cloud(seed: int, n: int = 600) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-15, 15, (n, 3)) * np.array([1, 1, 0.1])
    return np.column_stack([xyz, rng.uniform(0, 255, n)]).astype(np.float32)


def _database(descriptors: np.ndarray) -> MapDatabase:
    n = len(descriptors)
    return MapDatabase(
        descriptors=descriptors.astype(np.float32),
        ids=np.arange(n, dtype=np.int64),
        easting=400_000.0 + np.arange(n) * 2.0,
        northing=5_000_000.0 + np.arange(n) * 0.5,
        timestamp=np.arange(n, dtype=np.int64) * 10**9,
        site=np.full(n, "vineyard"),
        campaign=np.full(n, "05"),
        stage=np.full(n, "flowering"),
        run=np.where(np.arange(n) < n // 2, "run1", "run3"),
        sensor=np.full(n, "livox"),
        path=np.array([f"scan_{i}.csv" for i in range(n)]),
        zone="32N",
    )


@pytest.fixture(scope="module")
def bundle() -> MapBundle:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = build_model("minkunext_vine", **TINY).eval()
    describer = ModelDescriber(model)
    descriptors = describer.describe_clouds(_cloud(seed) for seed in range(12))
    head = RerankHead(descriptor_dim=8, inputs=("q", "d"), hidden=(16, 8))
    return MapBundle(
        model_name=model.name,
        model_config=model.config_dict(),
        state_dict={k: v.clone() for k, v in model.state_dict().items()},
        input_config=describer.input_config.model_dump(mode="json"),
        sensor="livox",
        database=_database(descriptors),
        head=head,
        rerank_k=5,
        distance_scale=0.25,
    )


@pytest.fixture()
def bundle_file(bundle: MapBundle, tmp_path: Path) -> Path:
    return write_bundle(tmp_path / "site.vlmap", bundle)


def test_round_trip_keeps_every_field(bundle: MapBundle, bundle_file: Path) -> None:
    back = read_bundle(bundle_file)
    for name, value in bundle.database.arrays().items():
        np.testing.assert_array_equal(back.database.arrays()[name], value)
    assert back.database.zone == "32N" and back.sensor == "livox"
    assert back.model_config == bundle.model_config and back.rerank_k == 5
    assert back.distance_scale == 0.25
    for key, tensor in bundle.state_dict.items():
        assert torch.equal(back.state_dict[key], tensor)
    assert back.head is not None
    for key, tensor in bundle.head.state_dict().items():
        assert torch.equal(back.head.state_dict()[key], tensor)
    with zipfile.ZipFile(bundle_file) as archive:
        manifest = json.loads(archive.read(MANIFEST))
        assert all(info.compress_type == zipfile.ZIP_STORED for info in archive.infolist())
    assert manifest["format"] == "vinelpr-map" and manifest["format_version"] == 1
    info = read_map_info(bundle_file)
    assert info.num_scans == 12 and info.runs == {"vineyard/05/run1": 6, "vineyard/05/run3": 6}
    assert "12 in UTM zone 32N" in info.format()


def test_localizer_matches_a_brute_force_search_and_the_head(
    bundle: MapBundle, bundle_file: Path
) -> None:
    localizer = Localizer.load(bundle_file, top_k=5, threshold=0.5)
    model = bundle.build_model()
    describer = ModelDescriber(model)
    db = bundle.database.descriptors.astype(np.float64)
    for seed in (3, 100):
        cloud = _cloud(seed)
        match = localizer.localize(cloud=cloud)
        q = describer.describe_clouds([cloud])
        dist = np.linalg.norm(db - q.astype(np.float64), axis=1)
        top = np.argsort(dist, kind="stable")[:5]
        probs = bundle.head.score_candidates(q, bundle.database.descriptors[top][None])[0]
        order = np.argsort(-probs, kind="stable")
        np.testing.assert_array_equal(match.ids, top[order])
        np.testing.assert_allclose(match.scores, probs[order], rtol=1e-5)
        np.testing.assert_allclose(match.distances, dist[top[order]], rtol=1e-4, atol=1e-6)
        assert match.confidence == pytest.approx(probs[order][0], rel=1e-6)
        assert match.known == (match.confidence >= 0.5)
        best = top[order][0]
        assert (match.easting, match.northing) == (
            bundle.database.easting[best],
            bundle.database.northing[best],
        )
        assert match.latency.forward > 0 and match.latency.rerank > 0
        assert match.latency.pairing_fusion == 0.0  # a single-sensor map fuses nothing


def test_distance_confidence_without_head(bundle: MapBundle) -> None:
    plain = MapBundle(**{**bundle.__dict__, "head": None})
    localizer = Localizer.from_bundle(plain, top_k=3, threshold=0.9)
    # A map scan queried again: distance ~0, confidence ~1.
    match = localizer.localize(cloud=_cloud(4))
    assert match.top_id == 4
    assert match.confidence == pytest.approx(1.0, abs=1e-3) and match.known
    expected = 1.0 / (1.0 + match.distances / 0.25)
    np.testing.assert_allclose(match.scores, expected)
    assert np.all(np.diff(match.scores) <= 0)
    with pytest.raises(LocalizeError, match="give cloud="):
        localizer.localize(velodyne=_cloud(1))


def _rewrite(source: Path, target: Path, edit) -> Path:
    """Copy a bundle member by member, letting ``edit(name, data)`` change the bytes."""
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for info in old.infolist():
            new.writestr(info.filename, edit(info.filename, old.read(info.filename)))
    return target


def test_wrong_version_is_refused(bundle_file: Path, tmp_path: Path) -> None:
    def bump(name: str, data: bytes) -> bytes:
        if name != MANIFEST:
            return data
        manifest = json.loads(data)
        manifest["format_version"] = 99
        return json.dumps(manifest).encode()

    bad = _rewrite(bundle_file, tmp_path / "v99.vlmap", bump)
    with pytest.raises(BundleError, match="format version 99"):
        read_bundle(bad)


def test_checksum_mismatch_is_refused(bundle_file: Path, tmp_path: Path) -> None:
    def flip(name: str, data: bytes) -> bytes:
        if name != DATABASE:
            return data
        changed = bytearray(data)
        changed[len(changed) // 2] ^= 0x01
        return bytes(changed)

    bad = _rewrite(bundle_file, tmp_path / "flipped.vlmap", flip)
    with pytest.raises(BundleError, match=f"checksum mismatch for member '{DATABASE}'"):
        read_bundle(bad)


def test_flipped_byte_in_the_file_is_refused(bundle_file: Path, tmp_path: Path) -> None:
    data = bytearray(bundle_file.read_bytes())
    with zipfile.ZipFile(bundle_file) as archive:
        info = archive.getinfo(MODEL)
    data[info.header_offset + 200] ^= 0xFF  # inside the stored weights
    bad = tmp_path / "corrupt.vlmap"
    bad.write_bytes(bytes(data))
    with pytest.raises(BundleError, match=r"corrupt|checksum"):
        read_bundle(bad)


@pytest.mark.parametrize("keep", [0.5, 0.99, 0.0])
def test_truncated_file_is_refused(bundle_file: Path, tmp_path: Path, keep: float) -> None:
    data = bundle_file.read_bytes()
    bad = tmp_path / "truncated.vlmap"
    bad.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(BundleError, match="truncated or corrupt"):
        read_bundle(bad)


def test_missing_file_and_other_zip_are_refused(tmp_path: Path) -> None:
    with pytest.raises(BundleError, match="not found"):
        read_bundle(tmp_path / "none.vlmap")
    other = tmp_path / "other.vlmap"
    with zipfile.ZipFile(other, "w") as archive:
        archive.writestr(MANIFEST, json.dumps({"format": "something-else"}))
    with pytest.raises(BundleError, match="not a vinelpr map bundle"):
        read_bundle(other)
    assert issubclass(BundleError, VinelprError)


def test_database_append_shifts_ids_and_checks_dimension() -> None:
    first = _database(np.eye(4, 8))
    second = _database(np.ones((2, 8)))
    joined = first.append(second)
    np.testing.assert_array_equal(joined.ids, [0, 1, 2, 3, 4, 5])
    assert joined.descriptors[:4].tobytes() == first.descriptors.tobytes()
    with pytest.raises(BundleError, match="dimension"):
        first.append(_database(np.ones((2, 3))))


def test_scan_context_matrices_round_trip_and_are_checked(
    bundle: MapBundle, tmp_path: Path
) -> None:
    matrices = np.random.default_rng(0).uniform(0, 3, (12, 20, 60)).astype(np.float32)
    with_sc = replace(bundle, database=replace(bundle.database, scan_context=matrices))
    back = read_bundle(write_bundle(tmp_path / "sc.vlmap", with_sc))
    np.testing.assert_array_equal(back.database.scan_context, matrices)
    assert read_bundle(write_bundle(tmp_path / "plain.vlmap", bundle)).database.scan_context is None
    bad = matrices.copy()
    bad[3, 2, 1] = np.nan
    with pytest.raises(BundleError, match="NaN or infinite scan_context"):
        replace(bundle.database, scan_context=bad)
    with pytest.raises(BundleError, match=r"must be \(12, R, S\)"):
        replace(bundle.database, scan_context=matrices[:5])
