"""Forward passes: shapes, finiteness, batch independence, invariances, gradients.

The large models are built once per module; clouds are small (a few hundred voxels).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from vinelpr.io import read_cloud
from vinelpr.models import build_model, collate_inputs
from vinelpr.preprocess.backbone import ModelInput, preprocess_cloud
from vinelpr.sparse import SparseTensor

REAL = Path(__file__).resolve().parent / "data" / "real"
SPARSE = ("minkunext_vine", "minkunext", "minkloc3dv2")
ALL = (*SPARSE, "pointnetvlad")


pytestmark = pytest.mark.usefixtures("one_torch_thread_per_module")


@pytest.fixture(scope="module")
def models() -> dict[str, torch.nn.Module]:
    torch.manual_seed(0)
    built = {name: build_model(name) for name in ALL}
    # give BatchNorm non-trivial running statistics so eval mode is a real test
    with torch.no_grad():
        for model in built.values():
            for m in model.modules():
                if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                    m.running_mean.uniform_(-0.1, 0.1)
                    m.running_var.uniform_(0.5, 1.5)
    return built


def small_cloud(seed: int, n: int = 400) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-25, 25, (n, 2))
    z = rng.uniform(-1.5, 2.5, n)
    return np.column_stack([xy, z, rng.uniform(0, 255, n)]).astype(np.float32)


def inputs_for(model: torch.nn.Module, clouds: list[np.ndarray]) -> list[ModelInput]:
    cfg = model.input_config()
    return [preprocess_cloud(c, cfg) for c in clouds]


@pytest.fixture(scope="module")
def clouds() -> list[np.ndarray]:
    return [small_cloud(s) for s in range(2)]


@pytest.mark.parametrize("name", ALL)
def test_shapes_and_finite_on_a_real_frame(models, name: str) -> None:
    model = models[name].eval()
    frame = read_cloud(REAL / "vlp16_revolution.csv")
    batch = collate_inputs(inputs_for(model, [frame, small_cloud(9)]))
    with torch.no_grad():
        out = model(batch)
    assert set(out) == {"global"}
    assert out["global"].shape == (2, model.descriptor_dim)
    assert out["global"].dtype == torch.float32
    assert torch.isfinite(out["global"]).all()


@pytest.mark.parametrize("name", ALL)
def test_batch_independence_in_eval_mode(models, clouds, name: str) -> None:
    model = models[name].eval()
    inputs = inputs_for(model, clouds)
    with torch.no_grad():
        together = model(collate_inputs(inputs))["global"]
        for i, item in enumerate(inputs):
            alone = model(collate_inputs([item]))["global"][0]
            torch.testing.assert_close(alone, together[i], rtol=1e-4, atol=1e-5)
    assert not torch.allclose(together[0], together[1])


@pytest.mark.parametrize("name", SPARSE)
def test_sparse_models_ignore_voxel_order_and_grid_shifts(models, clouds, name: str) -> None:
    model = models[name].eval()
    item = inputs_for(model, clouds[:1])[0]
    perm = np.random.default_rng(0).permutation(len(item.coords))
    shuffled = ModelInput("sparse", item.coords[perm], item.feats[perm])
    shifted = ModelInput("sparse", item.coords + np.array([32, -16, 48], np.int32), item.feats)
    with torch.no_grad():
        ref = model(collate_inputs([item]))["global"]
        for other in (shuffled, shifted):  # shifts by multiples of the coarsest stride (16)
            torch.testing.assert_close(
                model(collate_inputs([other]))["global"], ref, rtol=1e-4, atol=1e-5
            )


@pytest.mark.parametrize("name", SPARSE)
def test_sparse_models_build_the_last_forwards_maps_first(models, clouds, name: str) -> None:
    """The second forward builds the first one's kernel maps before any layer runs: the
    same maps, in the same order, and the same descriptors as a model without a plan."""
    model = models[name].eval()
    batch = collate_inputs(inputs_for(model, clouds))
    model.map_plan = None
    with torch.no_grad():
        fresh = model(batch)["global"]
        plan = model.map_plan
        assert plan is not None and plan.entries[0][0] == (1, 1, model.config.conv0_kernel_size)
        other = collate_inputs(inputs_for(model, clouds[::-1]))
        planned = model(other)["global"]
        model.map_plan = None
        unplanned = model(other)["global"]
    assert model.map_plan == plan
    assert torch.equal(planned, unplanned)
    torch.testing.assert_close(planned.flip(0), fresh, rtol=1e-4, atol=1e-5)


def test_pointnetvlad_ignores_point_order(models, clouds) -> None:
    model = models["pointnetvlad"].eval()
    item = inputs_for(model, clouds[:1])[0]
    assert item.points.shape == (4096, 3)
    perm = np.random.default_rng(1).permutation(4096)
    with torch.no_grad():
        ref = model(collate_inputs([item]))["global"]
        out = model(collate_inputs([ModelInput("points", points=item.points[perm])]))["global"]
    torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-5)


def _stride_coords(coords: torch.Tensor, stride: int) -> np.ndarray:
    c = coords.numpy().astype(np.int64)
    c[:, 1:] = np.floor_divide(c[:, 1:], stride) * stride
    return np.unique(c, axis=0)


@pytest.mark.parametrize(
    ("name", "stride"), [("minkunext_vine", 4), ("minkunext", 2), ("minkloc3dv2", 4)]
)
def test_feature_maps_lie_on_the_expected_stride(models, clouds, name: str, stride: int) -> None:
    model = models[name].eval()
    x: SparseTensor = collate_inputs(inputs_for(model, clouds[:2]))["sparse"]
    with torch.no_grad():
        feats = model.features(x)
    assert feats.stride == stride
    assert feats.num_channels == model.descriptor_dim
    got = np.unique(feats.coords.numpy().astype(np.int64), axis=0)
    np.testing.assert_array_equal(got, _stride_coords(x.coords, stride))


@pytest.mark.parametrize("name", ALL)
def test_gradients_reach_every_parameter(models, clouds, name: str) -> None:
    model = models[name].train()
    if name == "pointnetvlad":
        model = build_model(name, num_points=512).train()  # the same layers, fewer points
        # the transform nets' last layers start at zero (identity transform), which
        # blocks the gradient of the layers before them at the first step only
        with torch.no_grad():
            for tnet in (model.pointnet.input_transform, model.pointnet.feature_transform):
                tnet.out.weight.normal_(0, 1e-3)
    model.zero_grad(set_to_none=True)
    out = model(collate_inputs(inputs_for(model, clouds)))["global"]
    (out * torch.randn_like(out)).sum().backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    zero = [n for n, p in model.named_parameters() if p.grad is not None and not p.grad.any()]
    nonfinite = [
        n
        for n, p in model.named_parameters()
        if p.grad is not None and not torch.isfinite(p.grad).all()
    ]
    assert (missing, zero, nonfinite) == ([], [], [])
    model.zero_grad(set_to_none=True)
    model.eval()


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL)
def test_finite_on_a_full_size_fused_cloud(models, name: str) -> None:
    rng = np.random.default_rng(5)
    n = 120_000
    near = np.column_stack([rng.normal(0, 6, (n // 2, 2)), rng.uniform(-1.8, 2.5, n // 2)])
    far = np.column_stack([rng.uniform(-60, 60, (n // 2, 2)), rng.uniform(-1.8, 3, n // 2)])
    cloud = np.vstack([near, far]).astype(np.float32)
    model = models[name].eval()
    batch = collate_inputs(inputs_for(model, [cloud]))
    with torch.no_grad():
        out = model(batch)["global"]
    assert out.shape == (1, model.descriptor_dim) and torch.isfinite(out).all()
