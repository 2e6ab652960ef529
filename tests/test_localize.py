"""On-line localisation end to end: `vinelpr train` -> `map build` -> `localize`, checked
against the offline pipeline (describer + brute force + head), `vinelpr evaluate`, a map
extension, missing partner scans and a ROS bag written here with rosbags."""

from __future__ import annotations

import csv
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from fixture_dataset import make_fixture_dataset
from vinelpr.cli import main
from vinelpr.errors import BundleError
from vinelpr.experiments.evaluate import evaluate_run, evaluation_pairs
from vinelpr.fusion.dataset import fuse_dataset
from vinelpr.io import read_cloud, write_cloud
from vinelpr.localize import LocalizeError, Localizer, build_map, extend_map, read_bundle
from vinelpr.models import describe_manifest
from vinelpr.rerank import load_head
from vinelpr.rerank.geometry import scan_context_matrices, scan_context_of_cloud
from vinelpr.training.runs import load_run, load_scans

CONFIG = Path(__file__).parents[1] / "configs" / "minkunext_vine_demo.yaml"
TINY_MODEL = (
    "model.options={stem_channels: 8, encoder_channels: [8, 16, 16, 32], "
    "decoder_channels: 32, descriptor_dim: 32}"
)
RUN2 = ("vmd", "vineyard", "run2_05_v")


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("localize")
    data = make_fixture_dataset(
        base / "data", campaigns={"05": ("2025-06-25", "flowering")}, row_length=40.0
    )
    fuse_dataset(data, progress=False)
    runner = CliRunner()
    overrides = [
        f"data.root={data}",
        f"run.runs_dir={base / 'runs'}",
        "run.threads=1",
        "selection.sensor=fused",
        TINY_MODEL,
        "loss.matryoshka={enabled: true, dims: [8, 16, 32], weights: [1, 0.5, 0.25]}",
        "train.epochs=1",
        "train.progress=false",
        "validation.enabled=false",
    ]
    args = ["train", "--config", str(CONFIG)]
    for item in overrides:
        args += ["--set", item]
    trained = runner.invoke(main, args)
    assert trained.exit_code == 0, trained.output
    run = base / "runs" / "minkunext_vine_demo"
    head = base / "head.pt"
    result = runner.invoke(main, ["rerank", "train", str(run), "--steps", "30", "--out", str(head)])
    assert result.exit_code == 0, result.output
    bundle = base / "site.vlmap"
    built = runner.invoke(
        main,
        ["map", "build", "--model", str(run), "--data", str(data), "--runs", "run1,run3",
         "--rerank", str(head), "--out", str(bundle)],
    )  # fmt: skip
    assert built.exit_code == 0, built.output
    return {"base": base, "data": data, "run": run, "head": head, "bundle": bundle}


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _pair_files(data: Path, livox_stamp: int) -> tuple[Path, Path]:
    run_dir = data.joinpath(*RUN2) / "pointcloud"
    velodyne = min(
        (run_dir / "lidar3d_0").glob("*.csv"), key=lambda p: abs(int(p.stem) - livox_stamp)
    )
    return run_dir / "lidar3d_1" / f"{livox_stamp}.csv", velodyne


def test_bundle_queries_equal_the_offline_pipeline(setup: dict[str, Path]) -> None:
    loaded = load_run(setup["run"])
    scans = load_scans(loaded.config, setup["data"])
    map_scans = scans.where(run=["run1", "run3"])
    reference_db = describe_manifest(loaded.describer, map_scans)
    head = load_head(setup["head"])
    assert head.uses_geometry  # the default head: the pairs' Scan Context distance too
    reference_sc = scan_context_matrices(map_scans.path.tolist())
    bundle = read_bundle(setup["bundle"])
    np.testing.assert_allclose(bundle.database.descriptors, reference_db, atol=1e-5)
    np.testing.assert_array_equal(bundle.database.timestamp, map_scans.timestamp)
    localizer = Localizer.load(setup["bundle"], top_k=25)
    from vinelpr.sparse import products

    packed = {id(w) for w in products._Packing.cache}
    weights = [p for p in localizer.describer.model.parameters() if p.dim() == 3]
    if products.onednn_products() and products.packed_weights_on():
        # the products' packed weights are made at loading, not in the first scan
        assert any(id(w) in packed for w in weights)
    else:  # torch.mm computes the products (no AVX-512): no copy of any weight
        assert not any(id(w) in packed for w in weights)

    queries = scans.where(run="run2")
    for row in range(0, len(queries), 9):
        stamp = int(queries.timestamp[row])
        livox_file, velodyne_file = _pair_files(setup["data"], stamp)
        livox, velodyne = read_cloud(livox_file), read_cloud(velodyne_file)
        fused_file = queries.path[row]
        # Online fusion is the `vinelpr fuse` output, bit for bit.
        np.testing.assert_array_equal(localizer.fuse(livox, velodyne), read_cloud(fused_file))
        match = localizer.localize(livox=livox, velodyne=velodyne, timestamp=stamp)

        q = loaded.describer.describe_clouds([read_cloud(fused_file)])
        dist = np.linalg.norm(reference_db.astype(np.float64) - q.astype(np.float64), axis=1)
        top = np.argsort(dist, kind="stable")[:25]
        query_sc = scan_context_of_cloud(read_cloud(fused_file))[None]
        probs = head.score_candidates(
            q, reference_db[top][None], query_sc, reference_sc[top][None]
        )[0]
        order = np.argsort(-probs, kind="stable")
        np.testing.assert_array_equal(match.ids, top[order])
        # a heavy blend weight turns float32 descriptor noise into relative noise on
        # probabilities near 0; compare those absolutely
        np.testing.assert_allclose(match.scores, probs[order], rtol=1e-4, atol=1e-9)
        assert match.confidence == pytest.approx(float(probs[order][0]), rel=1e-4)
        assert match.easting == map_scans.easting[top[order][0]]
        assert match.latency.pairing_fusion > 0 and match.latency.rerank > 0


def test_localizing_run2_reproduces_evaluate_recall(setup: dict[str, Path]) -> None:
    base = setup["base"]
    result = evaluate_run(
        setup["run"], rerank_head=setup["head"], out_dir=base / "eval", echo=lambda _: None
    )
    (pair,) = result.pairs
    loaded = load_run(setup["run"])
    (eval_pair,) = evaluation_pairs(load_scans(loaded.config, setup["data"]))
    out = base / "run2.csv"
    cli = CliRunner().invoke(
        main,
        ["localize", str(setup["bundle"]), "--source", str(setup["data"]), "--runs", "run2",
         "--threshold", "0.3", "--out", str(out)],
    )  # fmt: skip
    assert cli.exit_code == 0, cli.output
    by_stamp = {int(r["timestamp"]): r for r in _rows(out)}
    # evaluate resamples run2 every metre: localise every scan, compare on its queries.
    assert len(by_stamp) > len(eval_pair.queries)
    rows = [by_stamp[int(t)] for t in eval_pair.queries.timestamp]
    reranked = pair.reranked
    evaluated = reranked.evaluated
    top1 = pair.database.positions[reranked.ids[:, 0]]
    estimates = np.array([[float(r["easting"]), float(r["northing"])] for r in rows])
    np.testing.assert_array_equal(estimates, top1)  # identical top-1 decisions
    truth = eval_pair.queries.positions()
    hits = np.linalg.norm(estimates - truth, axis=1) <= 5.0
    assert 100.0 * hits[evaluated].mean() == pytest.approx(reranked.result.recall_at_1, abs=1e-9)
    success = np.array([r["success"] == "1" for r in rows])
    np.testing.assert_array_equal(success, hits)
    for suffix in ("_pr.csv", "_pr.png", "_trajectory.png", "_summary.json"):
        assert (base / f"run2{suffix}").is_file()
    assert "F1max" in cli.output and "p95" in cli.output and "forward" in cli.output


def test_extend_keeps_old_descriptors_and_refuses_duplicates(setup: dict[str, Path]) -> None:
    base = setup["base"]
    first = build_map(setup["run"], setup["data"], runs=["run1"], out=base / "run1.vlmap")
    extended = extend_map(base / "run1.vlmap", setup["data"], runs=["run3"])
    n = len(first.database)
    back = read_bundle(base / "run1.vlmap")
    assert back.database.descriptors[:n].tobytes() == first.database.descriptors.tobytes()
    np.testing.assert_array_equal(back.database.ids, np.arange(len(back.database)))
    assert len(back.database) == len(extended.database) > n
    loaded = load_run(setup["run"])
    run3 = load_scans(loaded.config, setup["data"]).where(run="run3")
    np.testing.assert_allclose(
        back.database.descriptors[n:], describe_manifest(loaded.describer, run3), atol=1e-5
    )
    assert set(back.database.run[n:].tolist()) == {"run3"}
    with pytest.raises(BundleError, match="already in the map"):
        extend_map(base / "run1.vlmap", setup["data"], runs=["run3"])
    cli = CliRunner().invoke(
        main, ["map", "extend", str(base / "run1.vlmap"), "--data", str(setup["data"]),
               "--runs", "run1"],
    )  # fmt: skip
    assert cli.exit_code == 1 and "already in the map" in cli.output
    info = CliRunner().invoke(main, ["map", "info", str(base / "run1.vlmap")])
    assert info.exit_code == 0 and "vineyard/05/run3" in info.output


def test_cli_on_a_run_with_missing_partners(setup: dict[str, Path], tmp_path: Path) -> None:
    run_dir = shutil.copytree(setup["data"].joinpath(*RUN2), tmp_path / "run2_05_v")
    shutil.rmtree(run_dir / "pointcloud" / "fused")
    velodyne = sorted((run_dir / "pointcloud" / "lidar3d_0").glob("*.csv"))
    for path in velodyne[3:40:4]:
        path.unlink()
    removed = len(velodyne[3:40:4])
    out = tmp_path / "res.csv"
    cli = CliRunner().invoke(
        main, ["localize", str(setup["bundle"]), "--source", str(run_dir), "--out", str(out)]
    )
    assert cli.exit_code == 0, cli.output
    rows = _rows(out)
    livox = len(list((run_dir / "pointcloud" / "lidar3d_1").glob("*.csv")))
    assert len(rows) == livox - removed
    assert f"{removed} Livox scans without a Velodyne partner" in cli.output
    assert all(float(r["total_ms"]) > 0 and r["error_m"] for r in rows)


def _write_bag(path: Path, data: Path, count: int) -> list[int]:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from vinelpr.io.bags import register_livox_types

    store = get_typestore(Stores.ROS1_NOETIC)
    register_livox_types(store)
    types = store.types
    run_dir = data.joinpath(*RUN2)
    livox_files = sorted((run_dir / "pointcloud" / "lidar3d_1").glob("*.csv"))[:count]
    stamps = [int(p.stem) for p in livox_files]

    def header(stamp: int, frame: str):
        time = types["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
        return types["std_msgs/msg/Header"](seq=0, stamp=time, frame_id=frame)

    messages = []
    livox_type = "livox_ros_driver/msg/CustomMsg"
    for stamp, file in zip(stamps, livox_files, strict=True):
        points = read_cloud(file)
        point_type = types["livox_ros_driver/msg/CustomPoint"]
        pts = [
            point_type(offset_time=0, x=p[0], y=p[1], z=p[2], reflectivity=0, tag=0, line=0)
            for p in points.tolist()
        ]
        msg = types[livox_type](
            header=header(stamp, "livox"), timebase=stamp, point_num=len(pts), lidar_id=1,
            rsvd=np.zeros(3, dtype=np.uint8), points=pts,
        )  # fmt: skip
        messages.append(("/livox/lidar", livox_type, stamp, msg))
        _, velodyne_file = _pair_files(data, stamp)
        cloud = read_cloud(velodyne_file)
        record = np.zeros(len(cloud), dtype=[(n, "<f4") for n in ("x", "y", "z", "intensity")])
        for k, name in enumerate(("x", "y", "z", "intensity")):
            record[name] = cloud[:, k]
        fields = [
            types["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1)
            for k, n in enumerate(("x", "y", "z", "intensity"))
        ]
        v_stamp = int(velodyne_file.stem)
        msg = types["sensor_msgs/msg/PointCloud2"](
            header=header(v_stamp, "velodyne"), height=1, width=len(cloud), fields=fields,
            is_bigendian=False, point_step=16, row_step=16 * len(cloud),
            data=np.frombuffer(record.tobytes(), dtype=np.uint8), is_dense=True,
        )  # fmt: skip
        messages.append(("/velodyne_points", "sensor_msgs/msg/PointCloud2", v_stamp, msg))
    with open(run_dir / "gps.csv", newline="") as handle:
        fixes = [r for r in csv.DictReader(handle) if stamps[0] - 10**9 <= int(r["timestamp"])]
    for fix in fixes:
        if int(fix["timestamp"]) > stamps[-1] + 10**9:
            break
        stamp = int(fix["timestamp"])
        msg = types["sensor_msgs/msg/NavSatFix"](
            header=header(stamp, "gps"),
            status=types["sensor_msgs/msg/NavSatStatus"](status=2, service=1),
            latitude=float(fix["latitude"]), longitude=float(fix["longitude"]),
            altitude=float(fix["altitude"]), position_covariance=np.zeros(9),
            position_covariance_type=0,
        )  # fmt: skip
        messages.append(("/fix", "sensor_msgs/msg/NavSatFix", stamp, msg))
    with Writer(path) as writer:
        connections = {}
        for topic, msgtype, _, _ in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for topic, msgtype, stamp, msg in sorted(messages, key=lambda m: m[2]):
            writer.write(connections[topic], stamp, store.serialize_ros1(msg, msgtype))
    return stamps


def test_cli_on_a_ros_bag(setup: dict[str, Path], tmp_path: Path) -> None:
    bag = tmp_path / "run2.bag"
    stamps = _write_bag(bag, setup["data"], count=6)
    out = tmp_path / "bag.csv"
    cli = CliRunner().invoke(
        main,
        ["localize", str(setup["bundle"]), "--source", str(bag), "--topics",
         "livox=/livox/lidar,velodyne=/velodyne_points,gps=/fix", "--out", str(out)],
    )  # fmt: skip
    assert cli.exit_code == 0, cli.output
    rows = _rows(out)
    assert [int(r["timestamp"]) for r in rows] == stamps
    # The same scans localised from the run folder give the same answers.
    localizer = Localizer.load(setup["bundle"])
    for row, stamp in zip(rows, stamps, strict=True):
        livox_file, velodyne_file = _pair_files(setup["data"], stamp)
        match = localizer.localize(read_cloud(livox_file), read_cloud(velodyne_file))
        assert int(row["top1_id"]) == match.top_id
        assert float(row["confidence"]) == pytest.approx(match.confidence, rel=1e-6)
        assert row["true_easting"] and row["success"] in ("0", "1")
    assert (tmp_path / "bag_pr.png").is_file() and (tmp_path / "bag_trajectory.png").is_file()


def test_a_loaded_map_localises_on_one_thread_and_two_product_workers_and_restores_the_callers(
    setup: dict[str, Path],
) -> None:
    import os

    from vinelpr.sparse.workers import product_workers, set_product_workers

    loaded = load_run(setup["run"])
    queries = load_scans(loaded.config, setup["data"]).where(run="run2")
    cloud = read_cloud(queries.path[0])  # a fused scan
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        set_product_workers(1)
        localizer = Localizer.load(setup["bundle"])
        assert torch.get_num_threads() == 2 and product_workers() == 1  # loading changes nothing
        seen = []
        describe = localizer.describer.describe_inputs

        def recording(inputs):
            seen.append((torch.get_num_threads(), product_workers()))
            return describe(inputs)

        localizer.describer.describe_inputs = recording
        localizer.localize(cloud=cloud)
        # steady under load (bench_localize --load): one torch thread, two product workers
        assert seen == [(1, min(2, os.cpu_count() or 1))]
        assert torch.get_num_threads() == 2 and product_workers() == 1  # the caller's again
        # None: the caller's settings, whatever they are
        set_product_workers(2)
        keeping = Localizer.load(setup["bundle"], threads=None, product_workers=None)
        keeping.describer.describe_inputs = recording
        keeping.localize(cloud=cloud)
        assert seen[-1] == (2, 2)
        assert torch.get_num_threads() == 2 and product_workers() == 2
    finally:
        torch.set_num_threads(before)
        set_product_workers(1)


def test_inference_threads_restore_the_settings_when_the_block_fails() -> None:
    from vinelpr.localize.localizer import inference_threads
    from vinelpr.sparse.workers import product_workers, set_product_workers

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        set_product_workers(1)
        with pytest.raises(RuntimeError, match="inside"), inference_threads(1, 2):
            assert torch.get_num_threads() == 1
            raise RuntimeError("inside")
        assert torch.get_num_threads() == 2 and product_workers() == 1
    finally:
        torch.set_num_threads(before)
        set_product_workers(1)


def test_queued_scans_localised_together_match_one_by_one(setup: dict[str, Path]) -> None:
    from vinelpr.localize import Query

    localizer = Localizer.load(setup["bundle"], top_k=25)
    loaded = load_run(setup["run"])
    queries = load_scans(loaded.config, setup["data"]).where(run="run2")
    batch = []
    for row in range(0, min(len(queries), 20), 4):
        stamp = int(queries.timestamp[row])
        livox_file, velodyne_file = _pair_files(setup["data"], stamp)
        batch.append(Query(read_cloud(livox_file), read_cloud(velodyne_file), timestamp=stamp))
    together = localizer.localize_many(batch)
    assert len(together) == len(batch) >= 3
    for query, match in zip(batch, together, strict=True):
        alone = localizer.localize(query.livox, query.velodyne, timestamp=query.timestamp)
        np.testing.assert_array_equal(match.ids, alone.ids)
        np.testing.assert_allclose(match.scores, alone.scores, rtol=1e-4, atol=1e-9)
        assert match.timestamp == query.timestamp and match.known == alone.known
        # its own fusion, a share of the batch's forward pass
        assert match.latency.pairing_fusion > 0 and match.latency.forward > 0
    assert localizer.localize_many([]) == []


@pytest.mark.parametrize("name", ["bfloat16", "int8"])
def test_reduced_precision_products_localise_like_float32(
    setup: dict[str, Path], monkeypatch: pytest.MonkeyPatch, name: str
) -> None:
    """precision='bfloat16' or 'int8' runs the large convolutions' products in that
    precision (here the threshold is lowered to this small model's sizes): descriptors
    within about 1e-2 of float32 and the same best match for almost every scan."""
    from vinelpr.models import precision
    from vinelpr.sparse.int8 import int8_available

    if name == "int8" and not int8_available():
        pytest.skip("no FBGEMM int8 products here")
    with pytest.warns(UserWarning, match="large enough"):  # this small model, as it is
        Localizer.load(setup["bundle"], top_k=25, precision=name)
    monkeypatch.setitem(precision.DEFAULT_CHOICE, name, precision.LayerChoice(min_weights=2000))
    full = Localizer.load(setup["bundle"], top_k=25)
    reduced = Localizer.load(setup["bundle"], top_k=25, precision=name)
    convs = [m for m in reduced.describer.model.modules() if hasattr(m, "product_dtype")]
    large = [m.weight.numel() >= 2000 for m in convs]
    assert any(large) and not all(large)  # large layers reduced, small ones float32
    for conv, is_large in zip(convs, large, strict=True):
        assert conv.product_dtype == (precision.PRECISIONS[name] if is_large else None)
    loaded = load_run(setup["run"])
    queries = load_scans(loaded.config, setup["data"]).where(run="run2")
    clouds = [read_cloud(path) for path in queries.path[::3]]
    a = full.describer.describe_clouds(clouds)
    b = reduced.describer.describe_clouds(clouds)
    assert b.dtype == np.float32 and not np.array_equal(a, b)
    relative = np.linalg.norm(a - b, axis=1) / np.linalg.norm(a, axis=1)
    assert float(relative.max()) < 2e-2
    same = [
        full.localize(cloud=cloud).top_id == reduced.localize(cloud=cloud).top_id
        for cloud in clouds
    ]
    assert np.mean(same) >= 0.9
    with pytest.raises(ValueError, match="precision"):
        Localizer.load(setup["bundle"], precision="float16")


def test_an_unusable_scan_in_a_batch_skips_only_that_scan(
    setup: dict[str, Path], tmp_path: Path
) -> None:
    import shutil

    from vinelpr.localize import localize_frames, open_stream

    run = tmp_path / "run2_05_v"
    shutil.copytree(setup["data"].joinpath(*RUN2), run)
    livox = sorted((run / "pointcloud" / "lidar3d_1").glob("*.csv"))
    broken = livox[1]
    # one point at the sensor: nothing is left after cleaning, in either sensor
    origin = np.zeros((1, 4), np.float32)
    write_cloud(broken, origin)
    _, velodyne = _pair_files(setup["data"], int(broken.stem))
    write_cloud(run / "pointcloud" / "lidar3d_0" / velodyne.name, origin)
    localizer = Localizer.load(setup["bundle"])
    stream = open_stream(run, ("livox", "velodyne"))
    frames, matches, notes = localize_frames(localizer, stream.frames, progress=False, batch=4)
    assert len(frames) == len(matches) == len(stream.frames) - 1
    assert [f.timestamp for f in frames] == [
        f.timestamp for f in stream.frames if f.timestamp != int(broken.stem)
    ]
    assert len(notes) == 1 and broken.stem in notes[0] and "skipped" in notes[0]
    with pytest.raises(ValueError, match="batch must be >= 1"):
        localize_frames(localizer, stream.frames, progress=False, batch=0)


def test_a_map_with_a_scan_context_head_localises_as_evaluate_ranks(
    setup: dict[str, Path],
) -> None:
    """A head with the pairs' Scan Context distance ('sc'): the map carries its scans'
    matrices, localisation makes evaluate's top-1 decisions, extension adds matrices."""
    base = setup["base"] / "scan_context"
    base.mkdir()
    head = base / "head_sc.pt"
    runner = CliRunner()
    trained = runner.invoke(
        main,
        ["rerank", "train", str(setup["run"]), "--inputs", "q,d,sc", "--steps", "30",
         "--out", str(head)],
    )  # fmt: skip
    assert trained.exit_code == 0, trained.output
    assert load_head(head).uses_geometry
    bundle_path = base / "site.vlmap"
    build_map(setup["run"], setup["data"], runs=["run1", "run3"], rerank_head=head,
              out=bundle_path)  # fmt: skip
    bundle = read_bundle(bundle_path)
    loaded = load_run(setup["run"])
    scans = load_scans(loaded.config, setup["data"])
    map_scans = scans.where(run=["run1", "run3"])
    np.testing.assert_array_equal(
        bundle.database.scan_context, scan_context_matrices(map_scans.path.tolist())
    )
    result = evaluate_run(setup["run"], rerank_head=head, out_dir=base / "eval",
                          echo=lambda _: None)  # fmt: skip
    (pair,) = result.pairs
    (eval_pair,) = evaluation_pairs(scans)
    localizer = Localizer.load(bundle_path, top_k=25)
    queries = eval_pair.queries
    for row in range(0, len(queries), 7):
        stamp = int(queries.timestamp[row])
        livox_file, velodyne_file = _pair_files(setup["data"], stamp)
        match = localizer.localize(
            livox=read_cloud(livox_file), velodyne=read_cloud(velodyne_file), timestamp=stamp
        )
        top1 = pair.database.positions[pair.reranked.ids[row, 0]]
        assert (match.easting, match.northing) == tuple(top1)
        assert match.latency.rerank > 0
    extended = extend_map(bundle_path, setup["data"], runs=["run2"], out=base / "more.vlmap")
    n = len(bundle.database)
    run2 = scans.where(run="run2")
    np.testing.assert_array_equal(
        extended.database.scan_context[n:], scan_context_matrices(run2.path.tolist())
    )
    np.testing.assert_array_equal(extended.database.scan_context[:n], bundle.database.scan_context)
    bare = replace(bundle.database, scan_context=None)
    with pytest.raises(LocalizeError, match="no Scan Context matrices"):
        Localizer(localizer.describer, bare, sensor="fused", fusion=localizer.fusion,
                  extrinsic=localizer.extrinsic, head=localizer.head)  # fmt: skip
    with pytest.raises(BundleError, match="Scan Context matrices or neither"):
        bundle.database.append(bare)
