"""Hostile inputs and faults around trained runs, heads and map bundles: concurrent
writers and stale locks, non-finite training, corrupt checkpoints, full disks,
unwritable outputs, edited or forged bundles.

One small fused model, head and bundle are trained once for the module; every case
builds its bad input from copies, runs the command and checks the message, the exit
status and that nothing was lost or overwritten.
"""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from fixture_dataset import make_fixture_dataset
from hostile_files import Member, bomb_member, dead_pid, live_process, write_lock, zip_bytes
from vinelpr.checksum import checksum_path, sha256_bytes, verify_checksum
from vinelpr.cli import main
from vinelpr.errors import BundleError, ChecksumError, NonFiniteError
from vinelpr.fusion.dataset import fuse_dataset
from vinelpr.localize import Localizer, read_bundle, write_bundle
from vinelpr.locking import LOCK_NAME
from vinelpr.models import load_checkpoint, read_checkpoint, save_checkpoint
from vinelpr.rerank import load_head, save_head
from vinelpr.training.multistage import StepOutput

CONFIG = Path(__file__).parents[1] / "configs" / "minkunext_vine_demo.yaml"
TINY = [
    "model.options={stem_channels: 8, encoder_channels: [8, 16, 16, 32], "
    "decoder_channels: 32, descriptor_dim: 32}",
    "loss.matryoshka={enabled: true, dims: [8, 16, 32], weights: [1, 0.5, 0.25]}",
    "run.threads=1",
    "train.progress=false",
    "train.tensorboard=false",
    "validation.enabled=false",
]


def _cli(*args: object) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.output


def _error_line(output: str) -> str:
    lines = [line for line in output.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, output
    return lines[0]


def _train_args(data: Path, runs: Path, name: str, *extra: str) -> list[str]:
    args = ["train", "--config", str(CONFIG)]
    for item in [f"data.root={data}", f"run.runs_dir={runs}", f"run.name={name}", *TINY, *extra]:
        args += ["--set", item]
    return args


def _files(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("hostile_runs")
    data = make_fixture_dataset(
        base / "data", campaigns={"05": ("2025-06-25", "flowering")}, row_length=30.0
    )
    fuse_dataset(data, progress=False)
    runs = base / "runs"
    code, output = _cli(
        *_train_args(data, runs, "fused", "selection.sensor=fused", "train.epochs=1")
    )
    assert code == 0, output
    run = runs / "fused"
    head = base / "head.pt"
    code, output = _cli("rerank", "train", run, "--steps", "30", "--out", head)
    assert code == 0, output
    bundle = base / "site.vlmap"
    code, output = _cli(
        "map", "build", "--model", run, "--data", data, "--rerank", head, "--out", bundle
    )
    assert code == 0, output
    return {"base": base, "data": data, "runs": runs, "run": run, "head": head, "bundle": bundle}


@pytest.fixture
def live_pid():
    process = live_process()
    yield process.pid
    process.kill()
    process.wait()


def _quick(setup: dict[str, Path], runs: Path, name: str, *extra: str) -> list[str]:
    """A livox training of two tiny epochs."""
    return _train_args(
        setup["data"],
        runs,
        name,
        "selection.sensor=livox",
        "train.epochs=2",
        "train.batch_size=8",
        "train.max_batches_per_epoch=2",
        "train.milestones=[100]",
        f"train.cache_dir={runs / 'cache'}",
        *extra,
    )


# -- concurrent writers and stale locks ----------------------------------------------------


def test_second_training_of_a_locked_run_is_refused(
    setup: dict[str, Path], tmp_path: Path, live_pid: int
) -> None:
    runs = tmp_path / "runs"
    write_lock(runs / "exp" / LOCK_NAME, live_pid, "vinelpr train --set train.lr=0.01")
    code, output = _cli(*_quick(setup, runs, "exp", "train.lr=0.001"))
    line = _error_line(output)
    assert code == 1
    assert f"run {runs / 'exp'} is in use by pid {live_pid}" in line
    assert "vinelpr train --set train.lr=0.01" in line
    assert sorted(p.name for p in (runs / "exp").iterdir()) == [LOCK_NAME]  # nothing written
    # --force never breaks the lock of a live process
    code, output = _cli(*_quick(setup, runs, "exp"), "--force")
    assert code == 1 and "is in use by pid" in _error_line(output)


def test_stale_lock_is_reported_and_broken_with_force(
    setup: dict[str, Path], tmp_path: Path
) -> None:
    runs = tmp_path / "runs"
    pid = dead_pid()
    write_lock(runs / "exp" / LOCK_NAME, pid)
    code, output = _cli(*_quick(setup, runs, "exp"))
    line = _error_line(output)
    assert code == 1
    assert f"has a stale lock {runs / 'exp' / LOCK_NAME}: pid {pid}" in line
    assert "no longer runs" in line and "pass --force to break the lock" in line
    code, output = _cli(*_quick(setup, runs, "exp"), "--force")
    assert code == 0, output
    assert (runs / "exp" / "last.pt").is_file() and not (runs / "exp" / LOCK_NAME).exists()


def test_every_writer_takes_the_lock(setup: dict[str, Path], tmp_path: Path, live_pid: int) -> None:
    run, data, bundle = setup["run"], setup["data"], setup["bundle"]
    before = _files(run)
    head, bundle_out = tmp_path / "h.pt", tmp_path / "m.vlmap"
    rerank = ["rerank", "train", run, "--steps", "10", "--out", head]
    build = ["map", "build", "--model", run, "--data", data, "--out", bundle_out]
    extend = ["map", "extend", bundle, "--data", data, "--runs", "run2"]
    cache = tmp_path / "cache"
    cases = [
        (run / LOCK_NAME, ["evaluate", run]),
        (run / LOCK_NAME, ["rerank", "transductive", run, "--steps", "10"]),
        (run / LOCK_NAME, rerank),
        (tmp_path / ".h.pt.lock", rerank),
        (run / LOCK_NAME, build),
        (tmp_path / ".m.vlmap.lock", build),
        (bundle.with_name(f".{bundle.name}.lock"), extend),
        (tmp_path / "fused" / LOCK_NAME, ["fuse", data, "--out", tmp_path / "fused"]),
        (
            cache / "clouds-0123456789abcdef" / LOCK_NAME,
            ["cache", "clear", "--dir", cache, "--yes"],
        ),
    ]
    for lock, args in cases:
        write_lock(lock, live_pid)
        code, output = _cli(*args)
        assert code == 1, (args, output)
        assert f"is in use by pid {live_pid}" in _error_line(output), args
        lock.unlink()
    assert _files(run) == before
    assert not head.exists() and not bundle_out.exists()
    assert sorted(p.name for p in (tmp_path / "fused").iterdir()) == []


def test_import_bag_takes_the_run_lock(tmp_path: Path, live_pid: int) -> None:
    from test_hostile_inputs import _bag

    run = tmp_path / "out" / "vmd" / "vineyard" / "run1_01_v"
    write_lock(run / LOCK_NAME, live_pid)
    code, output = _cli(
        "import-bag", _bag(tmp_path / "a.bag", 0.0, 3), "--out", tmp_path / "out",
        "--lidar", "velodyne=/points",
    )  # fmt: skip
    assert code == 1 and f"is in use by pid {live_pid}" in _error_line(output)
    assert sorted(p.name for p in run.iterdir()) == [LOCK_NAME]


# -- non-finite training, weights and descriptors -----------------------------------------


def _poisoned_gradients(monkeypatch: pytest.MonkeyPatch, at_call: int, where: str) -> None:
    import vinelpr.training.trainer as trainer_module

    real = trainer_module.compute_gradients
    calls = {"n": 0}

    def compute(model, *args, **kwargs):
        out = real(model, *args, **kwargs)
        calls["n"] += 1
        if calls["n"] != at_call:
            return out
        if where == "loss":
            return StepOutput(float("nan"), out.stats, out.embeddings)
        next(p for p in model.parameters() if p.grad is not None).grad[0] = float("inf")
        return out

    monkeypatch.setattr(trainer_module, "compute_gradients", compute)


def test_non_finite_loss_stops_training_naming_the_step(
    setup: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    runs = tmp_path / "runs"
    _poisoned_gradients(monkeypatch, at_call=3, where="loss")
    code, output = _cli(*_quick(setup, runs, "nan"))
    line = _error_line(output)
    assert code == 1
    assert "training stopped at epoch 2, step 1: the loss is nan (lr 0.001)" in line
    assert "set train.on_nonfinite=skip" in line
    # epoch 1 is kept as it was saved: finite weights that load and verify
    model, payload = load_checkpoint(runs / "nan" / "last.pt")
    assert payload["extra"]["epoch"] == 1
    assert all(
        torch.isfinite(t).all() for t in model.state_dict().values() if t.is_floating_point()
    )
    assert verify_checksum(runs / "nan" / "last.pt")


def test_non_finite_gradient_names_the_parameter(
    setup: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _poisoned_gradients(monkeypatch, at_call=1, where="gradient")
    code, output = _cli(*_quick(setup, tmp_path / "runs", "grad"))
    line = _error_line(output)
    assert code == 1 and "epoch 1, step 1: the gradient of" in line and "NaN or infinity" in line
    assert not (tmp_path / "runs" / "grad" / "last.pt").exists()


def test_non_finite_steps_are_skipped_and_counted_only_when_configured(
    setup: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    runs = tmp_path / "runs"
    _poisoned_gradients(monkeypatch, at_call=2, where="loss")
    code, output = _cli(*_quick(setup, runs, "skip", "train.on_nonfinite=skip"))
    assert code == 0, output
    assert "skipped 1 steps with a non-finite loss" in output
    rows = json.loads((runs / "skip" / "metrics.json").read_text())
    assert [row["nonfinite_steps"] for row in rows] == [1, 0]


def test_non_finite_weights_are_never_saved(setup: dict[str, Path], tmp_path: Path) -> None:
    model, _ = load_checkpoint(setup["run"] / "best.pt")
    with torch.no_grad():
        next(iter(model.parameters())).fill_(float("nan"))
    target = tmp_path / "last.pt"
    target.write_bytes(b"earlier")
    with pytest.raises(NonFiniteError, match=r"refusing to save .*last\.pt: 1 of \d+ tensors"):
        save_checkpoint(target, model)
    assert target.read_bytes() == b"earlier"
    head = load_head(setup["head"])
    with torch.no_grad():
        next(iter(head.parameters())).fill_(float("inf"))
    with pytest.raises(NonFiniteError, match="refusing to save re-ranking head"):
        save_head(tmp_path / "head.pt", head)
    bundle = read_bundle(setup["bundle"])
    bundle.state_dict = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(NonFiniteError, match="refusing to save map bundle"):
        write_bundle(tmp_path / "m.vlmap", bundle)
    assert not (tmp_path / "head.pt").exists() and not (tmp_path / "m.vlmap").exists()


def test_non_finite_weights_from_elsewhere_fail_before_the_work(
    setup: dict[str, Path], tmp_path: Path
) -> None:
    """A checkpoint written elsewhere holding NaN weights (its descriptors would come out
    all zero): map build refuses it before describing a scan."""
    run = tmp_path / "nan_run"
    run.mkdir()
    shutil.copy(setup["run"] / "config.yaml", run / "config.yaml")
    payload = read_checkpoint(setup["run"] / "best.pt")
    name = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    payload["state_dict"][name] = torch.full_like(payload["state_dict"][name], float("nan"))
    torch.save(payload, run / "best.pt")  # no .sha256: a file from elsewhere
    out = tmp_path / "nan.vlmap"
    code, output = _cli("map", "build", "--model", run, "--data", setup["data"], "--out", out)
    line = _error_line(output)
    assert code == 1
    assert f"checkpoint {run / 'best.pt'}: 1 of" in line and f"(first: {name})" in line
    assert "describing" not in output and not out.exists()


class _NanModel(torch.nn.Module):
    """A backbone whose descriptors hold NaN (from the third cloud of every batch on)."""

    descriptor_dim = 32

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.inner = model

    def forward(self, batch):
        out = self.inner(batch)["global"].clone()
        out[2:] = float("nan")
        return {"global": out}


def test_non_finite_descriptors_are_errors(setup: dict[str, Path]) -> None:
    from vinelpr.models import describe_manifest
    from vinelpr.training.runs import load_run, load_scans

    loaded = load_run(setup["run"])
    loaded.describer.model = _NanModel(loaded.describer.model)
    scans = load_scans(loaded.config, setup["data"]).select(np.arange(4))
    with pytest.raises(NonFiniteError, match=f"the descriptor of scan {scans.path[2]} holds NaN"):
        describe_manifest(loaded.describer, scans)

    localizer = Localizer.load(setup["bundle"])
    localizer.describer.model = _NanModel(localizer.describer.model)
    cloud = np.random.default_rng(0).uniform(-10, 10, (2000, 4)).astype(np.float32)
    localizer.localize(cloud=cloud)  # one cloud: the first row, finite
    localizer.describer.model.forward = lambda batch: {"global": torch.full((1, 32), np.nan)}
    with pytest.raises(NonFiniteError, match="descriptors hold NaN or infinity"):
        localizer.localize(cloud=cloud)


# -- corrupt checkpoints and files ------------------------------------------------------------


def test_flipped_byte_in_last_pt_is_refused_on_resume(
    setup: dict[str, Path], tmp_path: Path
) -> None:
    runs = tmp_path / "runs"
    assert _cli(*_quick(setup, runs, "flip", "train.epochs=1"))[0] == 0
    last = runs / "flip" / "last.pt"
    data = bytearray(last.read_bytes())
    data[len(data) // 2] ^= 0x01
    last.write_bytes(bytes(data))
    before = _files(runs / "flip")
    code, output = _cli(*_quick(setup, runs, "flip"), "--resume")
    line = _error_line(output)
    assert code == 1
    assert f"{last}: checkpoint does not match its SHA-256 in last.pt.sha256" in line
    assert _files(runs / "flip") == before
    for path, loader in ((setup["head"], load_head), (setup["bundle"], read_bundle)):
        copy = tmp_path / path.name
        shutil.copy(path, copy)
        shutil.copy(checksum_path(path), checksum_path(copy))
        data = bytearray(copy.read_bytes())
        data[-100] ^= 0x10
        copy.write_bytes(bytes(data))
        with pytest.raises(ChecksumError, match="does not match its SHA-256"):
            loader(copy)


def test_full_disk_while_training_keeps_the_last_epoch(
    setup: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import vinelpr.utils

    runs = tmp_path / "runs"
    real = vinelpr.utils._write_all
    writes = {"last": 0}

    def write_all(handle, data):
        if Path(handle.name).name.startswith(".last.pt.") and ".sha256" not in handle.name:
            writes["last"] += 1
            if writes["last"] == 2:  # epoch 2's checkpoint: the disk is full
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(handle, data)

    monkeypatch.setattr(vinelpr.utils, "_write_all", write_all)
    code, output = _cli(*_quick(setup, runs, "full"))
    line = _error_line(output)
    assert code == 1
    assert f"cannot access {runs / 'full' / 'last.pt'}: No space left on device" in line
    assert "free some space" in line
    folder = runs / "full"
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp.pt") or p.name == LOCK_NAME]
    _, payload = load_checkpoint(folder / "last.pt")
    assert payload["extra"]["epoch"] == 1 and verify_checksum(folder / "last.pt")
    monkeypatch.setattr(vinelpr.utils, "_write_all", real)
    code, output = _cli(*_quick(setup, runs, "full"), "--resume")  # nothing was lost
    assert code == 0, output
    assert load_checkpoint(folder / "last.pt")[1]["extra"]["epoch"] == 2


def _deny_writes_under(monkeypatch: pytest.MonkeyPatch, folder: Path) -> None:
    """Make ``folder`` behave as a read-only folder (the tests may run as root)."""
    real_open = os.open

    def guarded(path, flags, *args, **kwargs):
        if flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT) and Path(path).absolute().is_relative_to(
            folder
        ):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", guarded)


def test_unwritable_outputs_fail_before_the_work(
    setup: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    readonly = tmp_path / "readonly"
    readonly.mkdir()
    _deny_writes_under(monkeypatch, readonly)
    bundle, data, run = setup["bundle"], setup["data"], setup["run"]
    source = data / "vmd" / "vineyard" / "run2_05_v"
    start = time.perf_counter()
    code, output = _cli("localize", bundle, "--source", source, "--out", readonly / "r.csv")
    line = _error_line(output)
    assert code == 1 and f"cannot write results {readonly / 'r.csv'}: Permission denied" in line
    assert "localised" not in output
    code, output = _cli(
        "map", "build", "--model", run, "--data", data, "--out", readonly / "m.vlmap"
    )
    assert code == 1 and "cannot write map bundle" in _error_line(output)
    assert "describing" not in output
    assert time.perf_counter() - start < 10.0
    assert list(readonly.iterdir()) == []

    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    code, output = _cli("localize", bundle, "--source", source, "--out", blocker / "r.csv")
    assert code == 1 and f"cannot write results {blocker / 'r.csv'}" in _error_line(output)
    code, output = _cli("map", "build", "--model", run, "--out", blocker / "m.vlmap")
    assert code == 1 and "cannot write map bundle" in _error_line(output)
    code, output = _cli(*_quick(setup, blocker, "x"))
    assert code == 1 and "a file stands where a folder is needed" in _error_line(output)
    assert blocker.read_text() == "not a folder"


def test_truncated_fused_file_in_fuse_and_map_build(setup: dict[str, Path], tmp_path: Path) -> None:
    data = tmp_path / "data"
    shutil.copytree(setup["data"], data)
    fused = sorted((data / "vmd" / "vineyard" / "run1_05_v" / "pointcloud" / "fused").glob("*.npz"))
    victim = fused[3]
    victim.write_bytes(victim.read_bytes()[:300])
    out = tmp_path / "m.vlmap"
    code, output = _cli("map", "build", "--model", setup["run"], "--data", data, "--out", out)
    line = _error_line(output)
    assert code == 1 and f"{victim}: not a loadable .npz archive (truncated or corrupt?)" in line
    assert not out.exists()
    code, output = _cli("fuse", data)  # the truncated file is fused again, the others kept
    assert code == 0, output
    assert "1 written" in output
    with zipfile.ZipFile(victim) as archive:
        assert archive.testzip() is None


# -- edited and forged bundles ---------------------------------------------------------------


def _rewrite_bundle(source: Path, target: Path, change) -> Path:
    """A copy of a bundle with members changed by ``change(name, bytes) -> bytes`` and the
    manifest's checksums updated to match (as an editor who knew the format would)."""
    with zipfile.ZipFile(source) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    manifest = json.loads(members.pop("manifest.json"))
    for name in members:
        members[name] = change(name, members[name])
        manifest["members"][name] = sha256_bytes(members[name])
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_STORED) as archive:
        archive.writestr("manifest.json", json.dumps(manifest))
        for name, data in members.items():
            archive.writestr(name, data)
    return target


def _localize(setup: dict[str, Path], bundle: Path, out: Path) -> tuple[int, str]:
    source = setup["data"] / "vmd" / "vineyard" / "run2_05_v"
    return _cli("localize", bundle, "--source", source, "--out", out)


def test_bundle_with_an_edited_bad_voxel_size(setup: dict[str, Path], tmp_path: Path) -> None:
    def edit(name: str, data: bytes) -> bytes:
        if name != "config.json":
            return data
        config = json.loads(data)
        config["fusion"]["voxel_size"] = 1e-300
        return json.dumps(config).encode()

    bundle = _rewrite_bundle(setup["bundle"], tmp_path / "edited.vlmap", edit)
    code, output = _localize(setup, bundle, tmp_path / "r.csv")
    line = _error_line(output)
    assert code == 1
    assert (
        "config.json fusion is invalid: voxel_size: Input should be greater than or equal" in line
    )
    assert "was the bundle edited?" in line
    assert not (tmp_path / "r.csv").exists()
    code, output = _cli("map", "info", bundle)
    assert code == 1 and "voxel_size" in _error_line(output)


def test_bundle_with_nan_eastings_fails_before_localising(
    setup: dict[str, Path], tmp_path: Path
) -> None:
    def edit(name: str, data: bytes) -> bytes:
        if name != "database.npz":
            return data
        with np.load(io.BytesIO(data)) as arrays:
            columns = {key: arrays[key] for key in arrays.files}
        columns["easting"][3] = np.nan
        buffer = io.BytesIO()
        np.savez(buffer, **columns)
        return buffer.getvalue()

    bundle = _rewrite_bundle(setup["bundle"], tmp_path / "nan.vlmap", edit)
    start = time.perf_counter()
    code, output = _localize(setup, bundle, tmp_path / "r.csv")
    line = _error_line(output)
    assert code == 1 and "1 of" in line and "map scans have a NaN or infinite easting" in line
    assert time.perf_counter() - start < 10.0
    assert "localised" not in output and not (tmp_path / "r.csv").exists()


def test_bundle_holding_a_deflate_bomb_is_refused_at_once(
    setup: dict[str, Path], tmp_path: Path
) -> None:
    with zipfile.ZipFile(setup["bundle"]) as archive:
        members = [
            Member.stored(n, archive.read(n)) for n in archive.namelist() if n != "database.npz"
        ]
    members.append(bomb_member("database.npz", 2 << 30))
    bomb = tmp_path / "bomb.vlmap"
    bomb.write_bytes(zip_bytes(members))
    assert bomb.stat().st_size < 12_000_000
    start = time.perf_counter()
    with pytest.raises(BundleError, match=r"member 'database\.npz' is compressed"):
        read_bundle(bomb)
    assert time.perf_counter() - start < 2.0
    code, output = _cli("map", "info", bomb)
    assert code == 1 and "uncompressed" in _error_line(output)
