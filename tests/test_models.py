"""Model construction: registry, parameter counts, configs, collate, checkpoints, MACs."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from torch import nn

from vinelpr.errors import ConfigError, VinelprError
from vinelpr.model_names import MODEL_NAMES
from vinelpr.models import (
    MODELS,
    BatchError,
    CheckpointError,
    EuclideanDatabase,
    ModelDescriber,
    build_model,
    collate_inputs,
    count_macs,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from vinelpr.models.layers import ECA, eca_kernel_size
from vinelpr.preprocess.backbone import ModelInput
from vinelpr.sparse import Conv3d, ConvTranspose3d, SparseTensor
from vinelpr.training.config import ModelSection

pytestmark = pytest.mark.usefixtures("one_torch_thread_per_module")


def _block(c_in: int, p: int) -> int:
    """Parameters of a MinkNeXt block, counted by hand from METHOD.md."""
    body = c_in * p + 2 * p + 27 * p * 4 * p + 8 * p + 27 * 4 * p * p + 2 * p
    return body + (c_in * p + 2 * p if c_in != p else 0)


def _down(c: int) -> int:
    return 8 * c * c + 2 * c


def _encoder() -> int:
    total = 125 * 32 + 64
    for c_in, c_out in ((32, 32), (32, 64), (64, 128), (128, 256)):
        total += _down(c_in) + _block(c_in, c_out)
    return total


def _eca_block(c_in: int, p: int) -> int:
    return (
        27 * c_in * p
        + 27 * p * p
        + 4 * p
        + eca_kernel_size(p)
        + (c_in * p + 2 * p if c_in != p else 0)
    )


def test_registry_names() -> None:
    assert set(MODELS) == {"minkunext_vine", "minkunext", "minkloc3dv2", "pointnetvlad"}


def test_the_names_table_is_the_registry_and_validates_training_configs() -> None:
    assert tuple(MODELS) == MODEL_NAMES
    assert all(cls.name == name for name, cls in MODELS.items())
    for name in MODEL_NAMES:
        assert ModelSection(name=name).name == name
    with pytest.raises(ValidationError, match="'minkloc3dv2' or 'pointnetvlad'"):
        ModelSection(name="resnet")


def test_model_names_and_the_cli_import_without_torch() -> None:
    code = (
        "import sys, vinelpr.model_names, vinelpr.cli, vinelpr.experiments.spec\n"
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize(
    ("name", "expected", "dim"),
    [
        ("minkunext_vine", 27_855_841, 192),
        ("minkunext", 39_764_449, 512),
        ("minkloc3dv2", 2_663_567, 256),
        ("pointnetvlad", 19_787_081, 256),
    ],
)
def test_exact_parameter_counts(name: str, expected: int, dim: int) -> None:
    model = build_model(name)
    assert model.num_parameters() == expected
    assert model.descriptor_dim == dim


def test_parameter_counts_match_hand_formulas() -> None:
    vine = _encoder() + 8 * 256 * 192 + 384 + _block(320, 192) + 8 * 192 * 192 + 1
    assert vine == 27_855_841
    full = _encoder() + 8 * 256 * 192 + 384 + _block(320, 192)
    full += 8 * 192 * 192 + 384 + _block(256, 192) + 8 * 192 * 128 + 256 + _block(160, 128)
    full += 128 * 512 + 512 + 1
    assert full == 39_764_449
    loc = 125 * 64 + 128
    c = 64
    for p in (64, 128, 64, 32):
        loc += _down(c) + _eca_block(c, p)
        c = p
    loc += (32 + 64 + 128) * 256 + 2 * 8 * 256 * 256 + 1
    assert loc == 2_663_567


def test_pointnetvlad_parameter_count_by_parts() -> None:
    def tnet(k: int, bn: bool) -> int:
        convs = (k * 64 + 64) + (64 * 128 + 128) + (128 * 1024 + 1024)
        fcs = (1024 * 512 + 512) + (512 * 256 + 256) + (256 * k * k + k * k)
        norms = 2 * (64 + 128 + 1024 + 512 + 256) if bn else 0
        return convs + fcs + norms

    mlp = sum(a * b + b + 2 * b for a, b in ((3, 64), (64, 64), (64, 64), (64, 128), (128, 1024)))
    vlad = 1024 * 64 + 2 * 64 + 1024 * 64 + 1024 * 64 * 256 + 2 * 256 + 256 * 256 + 2 * 256
    for bn in (True, False):
        model = build_model("pointnetvlad", transform_batch_norm=bn)
        assert model.num_parameters() == tnet(3, bn) + tnet(64, bn) + mlp + vlad


def test_eca_kernel_sizes_of_minkloc3dv2() -> None:
    assert [eca_kernel_size(c) for c in (32, 64, 128)] == [3, 3, 5]
    model = build_model("minkloc3dv2")
    by_width = {
        block.conv2.out_channels: block.eca.kernel_size for stage in model.stages for block in stage
    }
    assert by_width == {32: 3, 64: 3, 128: 5}
    assert sum(isinstance(m, ECA) for m in model.modules()) == 4


def test_eca_matches_hand_computation() -> None:
    torch.manual_seed(0)
    eca = ECA(8)  # kernel 3 (log2 8 = 3 -> 2 -> 3)
    coords = torch.tensor([[0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0]], dtype=torch.int32)
    feats = torch.randn(3, 8)
    out = eca(SparseTensor(coords, feats))
    w = eca.conv.weight.detach().reshape(3).numpy()
    f = feats.numpy()
    for rows in ([0, 1], [2]):  # the two batch items
        mean = np.pad(f[rows].mean(0), 1)
        gate = 1 / (1 + np.exp(-np.array([mean[c : c + 3] @ w for c in range(8)])))
        np.testing.assert_allclose(out.feats.detach().numpy()[rows], f[rows] * gate, rtol=1e-5)


def test_configurable_widths_and_descriptor_size() -> None:
    small = build_model(
        "minkunext_vine", encoder_channels=[8, 16, 16, 32], stem_channels=8,
        decoder_channels=24, descriptor_dim=64, input_feature="intensity",
    )  # fmt: skip
    assert small.descriptor_dim == 64
    assert small.input_config().cloud.use_intensity
    assert not build_model("minkloc3dv2").input_config().cloud.use_intensity
    ranged = build_model("minkloc3dv2", input_feature="range")
    assert ranged.input_config().cloud.use_range
    from vinelpr.config import PreprocessConfig
    from vinelpr.errors import ConfigError
    from vinelpr.training.runner import training_input_config

    with pytest.raises(ConfigError, match="input_feature='range'"):
        training_input_config(ranged, PreprocessConfig())
    assert training_input_config(ranged, PreprocessConfig(use_range=True)).cloud.use_range
    loc = build_model("minkloc3dv2", planes=[16, 32, 16], layers=[1, 2, 1], descriptor_dim=48)
    assert loc.descriptor_dim == 48 and len(loc.stages[1]) == 2
    pnv = build_model("pointnetvlad", num_points=512, num_clusters=8, descriptor_dim=32)
    assert pnv.input_config().kind == "points" and pnv.input_config().num_points == 512
    assert build_model("minkunext", decoder_channels=[32, 32, 16]).descriptor_dim == 512


@pytest.mark.parametrize(
    ("name", "kwargs", "fragment"),
    [
        ("resnet", {}, "unknown model 'resnet'"),
        ("minkunext_vine", {"descriptor_dimm": 3}, "descriptor_dimm: unknown key"),
        ("minkunext_vine", {"encoder_channels": [1, 2]}, "encoder_channels"),
        ("minkloc3dv2", {"layers": [1, 1]}, "layers"),
        ("minkloc3dv2", {"num_top_down": 9}, "num_top_down"),
        ("pointnetvlad", {"num_clusters": 0}, "num_clusters"),
        ("minkunext", {"input_feature": "colour"}, "input_feature"),
    ],
)
def test_bad_configs_are_clear_errors(name: str, kwargs: dict, fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment):
        build_model(name, **kwargs)


# -- collate ---------------------------------------------------------------------------


def test_collate_sparse_adds_batch_column() -> None:
    a = ModelInput(
        "sparse", np.array([[0, 0, 0], [1, 2, 3]], np.int32), np.ones((2, 1), np.float32)
    )
    b = ModelInput("sparse", np.array([[5, 5, 5]], np.int32), np.full((1, 1), 0.5, np.float32))
    batch = collate_inputs([a, b])
    assert batch["kind"] == "sparse" and batch["batch_size"] == 2
    st = batch["sparse"]
    np.testing.assert_array_equal(st.coords.numpy(), [[0, 0, 0, 0], [0, 1, 2, 3], [1, 5, 5, 5]])
    np.testing.assert_allclose(st.feats.numpy().ravel(), [1, 1, 0.5])


def test_collate_points_and_errors() -> None:
    p = [ModelInput("points", points=np.full((16, 3), i, np.float32)) for i in range(3)]
    batch = collate_inputs(p)
    assert batch["points"].shape == (3, 16, 3) and float(batch["points"][2, 0, 0]) == 2.0
    with pytest.raises(BatchError):
        collate_inputs([])
    with pytest.raises(BatchError, match="several kinds"):
        collate_inputs([p[0], ModelInput("sparse", np.zeros((1, 3), np.int32), np.ones((1, 1)))])
    with pytest.raises(BatchError, match="one"):
        collate_inputs([p[0], ModelInput("points", points=np.zeros((8, 3), np.float32))])
    with pytest.raises(BatchError, match="Scan Context"):
        collate_inputs([ModelInput("scancontext", points=np.zeros((8, 3), np.float32))])
    with pytest.raises(BatchError, match="sparse"):
        build_model("minkloc3dv2", planes=[8], layers=[1], num_top_down=1)(batch)
    assert issubclass(BatchError, VinelprError)


# -- checkpoints -----------------------------------------------------------------------


def _tiny_vine():
    return build_model(
        "minkunext_vine", encoder_channels=[4, 8, 8, 8], stem_channels=4,
        decoder_channels=8, descriptor_dim=16,
    )  # fmt: skip


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    model = _tiny_vine()
    with torch.no_grad():
        model.pool.p.fill_(2.5)
        model.up4.bn.running_mean.uniform_()
    path = save_checkpoint(tmp_path / "ckpt" / "m.pt", model, extra={"epoch": 3, "recall": 0.9})
    names = sorted(p.name for p in path.parent.iterdir())
    assert names == ["m.pt", "m.pt.sha256"]  # no temporary left behind
    loaded, payload = load_checkpoint(path)
    assert type(loaded) is type(model) and not loaded.training
    assert payload["model"] == "minkunext_vine" and payload["extra"]["epoch"] == 3
    assert payload["config"]["descriptor_dim"] == 16
    for (k, v), (k2, v2) in zip(
        model.state_dict().items(), loaded.state_dict().items(), strict=True
    ):
        assert k == k2 and torch.equal(v, v2)


def test_checkpoint_errors(tmp_path: Path) -> None:
    model = _tiny_vine()
    good = save_checkpoint(tmp_path / "good.pt", model)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_checkpoint(truncated)
    payload = read_checkpoint(good)
    for change, fragment in (
        ({"format_version": 99}, "format version 99"),
        ({"model": "resnet"}, "unknown model 'resnet'"),
        ({"format": "other"}, "not a vinelpr model checkpoint"),
        ({"config": {**payload["config"], "descriptor_dim": 17}}, "weights do not fit"),
    ):
        bad = tmp_path / "bad.pt"
        torch.save({**payload, **change}, bad)
        with pytest.raises(CheckpointError, match=fragment):
            load_checkpoint(bad)
    with pytest.raises(CheckpointError):
        save_checkpoint(tmp_path / "x.pt", nn.Linear(2, 2))  # type: ignore[arg-type]
    with pytest.raises(CheckpointError, match="plain Python values"):
        save_checkpoint(good, model, extra={"when": Path("x")})
    assert read_checkpoint(good)["extra"] == {}  # the good file was left alone


# -- MACs ------------------------------------------------------------------------------


class _Probe(nn.Module):
    """k3 conv, k2 s2 conv, transposed conv back, and a dense linear head."""

    def __init__(self) -> None:
        super().__init__()
        self.sub = Conv3d(2, 3, 3)
        self.down = Conv3d(3, 4, 2, stride=2)
        self.up = ConvTranspose3d(4, 5, 2, 2)
        self.head = nn.Linear(5, 7)

    def forward(self, x: SparseTensor) -> torch.Tensor:
        y = self.up(self.down(self.sub(x)))
        return self.head(y.feats)


def _random_sparse(n: int, extent: int, seed: int, channels: int = 2) -> SparseTensor:
    rng = np.random.default_rng(seed)
    xyz = np.unique(rng.integers(0, extent, (n, 3)), axis=0)
    coords = np.hstack([np.zeros((len(xyz), 1), int), xyz]).astype(np.int32)
    return SparseTensor(torch.from_numpy(coords), torch.randn(len(xyz), channels))


def test_count_macs_against_brute_force_pairs() -> None:
    x = _random_sparse(300, 10, seed=1)
    xyz = x.coords[:, 1:].numpy().astype(int)
    diff = np.abs(xyz[:, None, :] - xyz[None, :, :]).max(axis=2)
    sub_pairs = int((diff <= 1).sum())  # every (voxel, neighbour within the 3^3 cube) pair
    n_coarse = len(np.unique(xyz // 2, axis=0))
    report = count_macs(_Probe(), x)
    rows = {r.name: r for r in report.layers}
    assert rows["sub"].pairs == sub_pairs and rows["sub"].macs == sub_pairs * 2 * 3
    assert rows["down"].pairs == len(xyz) and rows["down"].macs == len(xyz) * 3 * 4
    assert rows["up"].pairs == len(xyz) and rows["up"].macs == len(xyz) * 4 * 5
    assert rows["head"].macs == len(xyz) * 5 * 7
    assert report.total == sum(r.macs for r in rows.values())
    assert report.params == sum(p.numel() for p in _Probe().parameters())
    assert n_coarse < len(xyz)
    assert "total" in report.format()


def test_count_macs_pointnetvlad_by_shapes() -> None:
    model = build_model("pointnetvlad", num_points=128, transform_batch_norm=False)
    n, b = 128, 2
    report = count_macs(model, {"kind": "points", "batch_size": b, "points": torch.randn(b, n, 3)})

    def tnet(k: int) -> int:
        return n * (k * 64 + 64 * 128 + 128 * 1024) + 1024 * 512 + 512 * 256 + 256 * k * k

    mlp = n * (3 * 64 + 64 * 64 + 64 * 64 + 64 * 128 + 128 * 1024)
    transforms = n * (3 * 3 + 64 * 64)
    vlad = n * 1024 * 64 * 2 + 1024 * 64 * 256 + 256 * 256
    assert report.total == b * (tnet(3) + tnet(64) + mlp + transforms + vlad)
    assert report.per_cloud == report.total / 2


def test_count_macs_restores_training_mode() -> None:
    model = _tiny_vine().train()
    x = _random_sparse(200, 12, seed=2, channels=1)
    report = count_macs(model, {"kind": "sparse", "batch_size": 1, "sparse": x})
    assert model.training
    stem = next(r for r in report.layers if r.name == "encoder.conv0.0")
    xyz = x.coords[:, 1:].numpy().astype(int)
    within = (np.abs(xyz[:, None] - xyz[None]).max(axis=2) <= 2).sum()  # k5 neighbourhood
    assert stem.pairs == within and stem.macs == within * 1 * 4
    assert math.isclose(report.per_cloud, report.total)


# -- common retrieval interface ----------------------------------------------------------


def test_model_describer_describes_in_eval_mode_and_leaves_the_caller_s_mode(
    monkeypatch,
) -> None:
    """A model in training mode, or with any module in it, is described in eval mode
    and put back as it was; a model in eval mode throughout is not switched at all."""
    model = _tiny_vine()
    rng = np.random.default_rng(5)
    clouds = [
        np.column_stack([rng.uniform(-20, 20, (400, 2)), rng.uniform(-1, 2, 400)]) for _ in range(2)
    ]
    describer = ModelDescriber(model, batch_size=2)
    model.eval()
    reference = describer.describe_clouds(clouds)
    model.train()
    np.testing.assert_array_equal(describer.describe_clouds(clouds), reference)
    assert all(module.training for module in model.modules())
    model.eval()
    norm = next(m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._NormBase))
    norm.train()  # one module left in training mode: batch statistics would differ
    np.testing.assert_array_equal(describer.describe_clouds(clouds), reference)
    assert not any(module.training for module in model.modules())
    switches = []
    monkeypatch.setattr(torch.nn.Module, "train", lambda self, mode=True: switches.append(mode))
    np.testing.assert_array_equal(describer.describe_clouds(clouds), reference)
    assert switches == []


def test_model_describer_and_euclidean_database() -> None:
    model = _tiny_vine()
    rng = np.random.default_rng(3)
    clouds = [
        np.column_stack([rng.uniform(-20, 20, (400, 2)), rng.uniform(-1, 2, 400)]) for _ in range(4)
    ]
    describer = ModelDescriber(model, batch_size=3)
    assert model.training  # describing does not change the caller's mode
    descs = describer.describe_clouds(clouds)
    assert descs.shape == (4, 16) and descs.dtype == np.float32
    model.eval()
    with torch.no_grad():
        from vinelpr.preprocess.backbone import preprocess_cloud

        one = model(collate_inputs([preprocess_cloud(clouds[2], model.input_config())]))
    np.testing.assert_allclose(descs[2], one["global"][0].numpy(), rtol=1e-4, atol=1e-6)
    db = describer.build_database(descs)
    result = db.query(descs + 1e-4, k=2)
    np.testing.assert_array_equal(result.indices[:, 0], np.arange(4))
    brute = np.linalg.norm(descs[:, None] - descs[None], axis=2)
    np.testing.assert_allclose(
        EuclideanDatabase(descs).query(descs, k=4).distances, np.sort(brute, 1), atol=1e-4
    )
    padded = EuclideanDatabase(descs[:1]).query(descs, k=3)
    assert (padded.indices[:, 1:] == -1).all() and np.isinf(padded.distances[:, 1:]).all()
