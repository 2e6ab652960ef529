"""SparseTensor validation, feature-wise modules, concatenation, pooling and quantisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from vinelpr.errors import VinelprError
from vinelpr.sparse import (
    GELU,
    BatchNorm,
    Conv3d,
    Dropout,
    GeM,
    LayerNorm,
    MapPlan,
    ReLU,
    SparseTensor,
    SparseTensorError,
    cat,
    collate,
    global_avg_pool,
    global_max_pool,
    sparse_quantize,
)

DT = torch.float64


def make(seed: int = 0, counts=(30, 20, 25), channels: int = 4) -> SparseTensor:
    gen = torch.Generator().manual_seed(seed)
    parts = []
    for b, n in enumerate(counts):
        xyz = torch.unique(torch.randint(-6, 6, (n, 3), generator=gen), dim=0)
        parts.append(torch.cat([torch.full((xyz.shape[0], 1), b), xyz], 1))
    coords = torch.cat(parts).int()
    feats = torch.randn(coords.shape[0], channels, dtype=DT, generator=gen)
    return SparseTensor(coords, feats)


# --------------------------------------------------------------------------- tensor


def test_construction_and_properties() -> None:
    x = make()
    assert x.coords.dtype == torch.int32 and x.coords.shape[1] == 4
    assert x.C is x.coords and x.F is x.feats
    assert x.batch_size == 3 and x.stride == 1 and len(x) == x.feats.shape[0]
    assert x.num_channels == 4
    assert torch.equal(x.batch_index(), x.coords[:, 0].long())
    y = x.replace(x.feats[:, :2])
    assert y.manager is x.manager and y.num_channels == 2
    moved = x.to("cpu")
    assert moved.manager is not x.manager and torch.equal(moved.coords, x.coords)
    assert "SparseTensor(n=" in repr(x)
    padded = SparseTensor(x.coords, x.feats, batch_size=5)
    assert padded.batch_size == 5


@pytest.mark.parametrize(
    ("coords", "feats", "stride", "match"),
    [
        (torch.zeros(3, 3, dtype=torch.int32), torch.zeros(3, 1), 1, "shape"),
        (torch.zeros(3, 4), torch.zeros(3, 1), 1, "integer"),
        (torch.zeros(3, 4, dtype=torch.int32), torch.zeros(2, 1), 1, "feats must have shape"),
        (torch.zeros(1, 4, dtype=torch.int32), torch.zeros(1, 1, dtype=torch.int32), 1, "float"),
        (torch.tensor([[0, 1, 2, 2]], dtype=torch.int32), torch.zeros(1, 1), 2, "multiples"),
        (torch.tensor([[-1, 0, 0, 0]], dtype=torch.int32), torch.zeros(1, 1), 1, "batch"),
        (torch.tensor([[0, 1, 2, 3]] * 2, dtype=torch.int32), torch.zeros(2, 1), 1, "duplicate"),
        (torch.zeros(1, 4, dtype=torch.int32), torch.zeros(1, 1), 0, "stride"),
        (torch.tensor([[0, 2**40, 0, 0]]), torch.zeros(1, 1), 1, "int32"),
    ],
)
def test_bad_tensors_raise(coords, feats, stride, match) -> None:
    with pytest.raises(SparseTensorError, match=match):
        SparseTensor(coords, feats, stride=stride)


def test_errors_are_project_errors() -> None:
    assert issubclass(SparseTensorError, VinelprError)
    assert issubclass(SparseTensorError, ValueError)


def test_batch_size_smaller_than_batch_index_raises() -> None:
    x = make()
    with pytest.raises(SparseTensorError, match="batch_size"):
        SparseTensor(x.coords, x.feats, batch_size=2)


def test_from_manager_checks_the_row_count() -> None:
    x = make()
    with pytest.raises(SparseTensorError, match="feats must have shape"):
        x.replace(x.feats[:-1])


# --------------------------------------------------------------------------- modules


def test_batchnorm_matches_batchnorm1d_in_train_and_eval() -> None:
    x = make()
    ours, ref = BatchNorm(4).double(), torch.nn.BatchNorm1d(4).double()
    for _ in range(3):
        torch.testing.assert_close(ours(x).feats, ref(x.feats))
    ours.eval()
    ref.eval()
    torch.testing.assert_close(ours(x).feats, ref(x.feats))
    torch.testing.assert_close(ours.running_mean, ref.running_mean)


def test_layernorm_normalises_each_voxel_over_channels() -> None:
    x = make()
    y = LayerNorm(4, eps=1e-6).double()(x).feats
    f = x.feats
    expected = (f - f.mean(1, keepdim=True)) / torch.sqrt(
        f.var(1, unbiased=False, keepdim=True) + 1e-6
    )
    torch.testing.assert_close(y, expected)


def test_activations_and_dropout() -> None:
    x = make()
    torch.testing.assert_close(ReLU()(x).feats, x.feats.clamp(min=0))
    gelu = 0.5 * x.feats * (1 + torch.erf(x.feats / math.sqrt(2)))
    torch.testing.assert_close(GELU()(x).feats, gelu)
    drop = Dropout(0.5)
    drop.eval()
    assert torch.equal(drop(x).feats, x.feats)
    drop.train()
    torch.manual_seed(0)
    out = drop(x).feats
    kept = out != 0
    assert 0.2 < kept.double().mean() < 0.8
    torch.testing.assert_close(out[kept], 2 * x.feats[kept])
    for module in (ReLU(), GELU(), drop, BatchNorm(4).double(), LayerNorm(4).double()):
        assert module(x).manager is x.manager
        with pytest.raises(SparseTensorError, match="SparseTensor"):
            module(x.feats)


@pytest.mark.parametrize("threads", [1, 2])
def test_gelu_in_row_windows_has_the_bits_of_torch_gelu(threads: int) -> None:
    """The row-windowed GELU (a few row counts for oneDNN's kernels) equals
    torch.nn.functional.gelu bit for bit at row counts around the window sizes, with and
    without autograd (the multistage training recomputes the no-grad forward with it),
    for non-contiguous and float64 features, and matches the erf formula."""
    from vinelpr.sparse.nn import GELU_WINDOW_MIN_ROWS, gelu

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        gen = torch.Generator().manual_seed(0)
        sizes = [
            GELU_WINDOW_MIN_ROWS - 1,
            GELU_WINDOW_MIN_ROWS,
            513,
            575,
            576,
            577,
            1041,
            2058,
            4097,
        ]
        for n in sizes:
            for c in (1, 32, 96):
                x = 3 * torch.randn(n, c, generator=gen)
                with torch.no_grad():
                    assert torch.equal(gelu(x), torch.nn.functional.gelu(x)), (n, c)
        x = 3 * torch.randn(1041, 32, generator=gen)
        reference = 0.5 * x.double() * (1 + torch.erf(x.double() / math.sqrt(2)))
        torch.testing.assert_close(gelu(x).double(), reference, rtol=1e-6, atol=1e-6)
        assert torch.equal(gelu(x.t()), torch.nn.functional.gelu(x.t()))  # not contiguous
        assert torch.equal(gelu(x.double()), torch.nn.functional.gelu(x.double()))
        leaf = x.clone().requires_grad_(True)
        y = gelu(leaf)
        assert y.grad_fn is not None
        with torch.no_grad():
            assert torch.equal(y, gelu(leaf))
        y.sum().backward()
        assert leaf.grad is not None and torch.isfinite(leaf.grad).all()
    finally:
        torch.set_num_threads(previous)
    tanh = GELU(approximate="tanh")
    sparse = make()
    torch.testing.assert_close(
        tanh(sparse).feats, torch.nn.functional.gelu(sparse.feats, approximate="tanh")
    )


def test_cat_on_same_coordinates_and_errors() -> None:
    x = make()
    y = x.replace(x.feats * 2)
    z = cat(x, y)
    assert z.num_channels == 8 and z.manager is x.manager
    torch.testing.assert_close(z.feats, torch.cat([x.feats, x.feats * 2], 1))
    assert cat([x, y, x]).num_channels == 12
    twin = SparseTensor(x.coords.clone(), x.feats)  # equal rows, another manager
    assert cat(x, twin).num_channels == 8
    down = Conv3d(4, 4, 2, stride=2).double()(x)
    with pytest.raises(SparseTensorError, match="coordinates"):
        cat(x, down)
    with pytest.raises(SparseTensorError, match="coordinates"):
        cat(x, make(seed=1))
    with pytest.raises(SparseTensorError, match="two"):
        cat(x)


# --------------------------------------------------------------------------- pooling


def _per_item(x: SparseTensor, fn) -> torch.Tensor:
    return torch.stack([fn(x.feats[x.coords[:, 0] == b]) for b in range(x.batch_size)])


def test_global_pools_match_per_item_reductions() -> None:
    x = make()
    torch.testing.assert_close(global_avg_pool(x), _per_item(x, lambda f: f.mean(0)))
    torch.testing.assert_close(global_max_pool(x), _per_item(x, lambda f: f.max(0).values))
    gem = GeM(p=3.0, eps=1e-6).double()
    ref = _per_item(x, lambda f: f.clamp(min=1e-6).pow(3).mean(0).pow(1 / 3))
    torch.testing.assert_close(gem(x), ref)
    assert [n for n, _ in gem.named_parameters()] == ["p"]
    assert list(GeM(learnable=False).parameters()) == []


def test_gem_gradients_reach_p_and_features() -> None:
    x = make()
    feats = x.feats.clone().requires_grad_(True)
    gem = GeM().double()
    gem(x.replace(feats)).sum().backward()
    assert gem.p.grad is not None and torch.isfinite(gem.p.grad).all()
    assert torch.isfinite(feats.grad).all() and feats.grad.abs().sum() > 0


def test_pooling_an_empty_batch_item_gives_zeros() -> None:
    x = make()
    padded = SparseTensor(x.coords, x.feats, batch_size=4)
    feats = padded.feats.clone().requires_grad_(True)
    padded = padded.replace(feats)
    for pool in (global_avg_pool, global_max_pool, GeM().double()):
        out = pool(padded)
        assert out.shape == (4, 4) and torch.equal(out[3], torch.zeros(4, dtype=DT))
    GeM().double()(padded).sum().backward()
    assert torch.isfinite(feats.grad).all()


def test_max_pool_gradient_goes_to_the_maximum() -> None:
    x = make()
    feats = x.feats.clone().requires_grad_(True)
    global_max_pool(x.replace(feats)).sum().backward()
    assert torch.equal(feats.grad.sum(0), torch.full((4,), 3.0, dtype=DT))


# --------------------------------------------------------------------------- quantisation


def _brute_quantize(points: np.ndarray, voxel) -> tuple[list[tuple[int, ...]], list[int]]:
    first: dict[tuple[int, ...], int] = {}
    for i, p in enumerate(points):
        key = tuple(math.floor(v / s) for v, s in zip(p, np.broadcast_to(voxel, 3), strict=True))
        first.setdefault(key, i)
    keys = sorted(first)
    return keys, [first[k] for k in keys]


@pytest.mark.parametrize("voxel", [0.5, (0.5, 1.0, 0.25)])
def test_sparse_quantize_matches_brute_force(voxel) -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(0, 2, (500, 3)).astype(np.float32)
    coords, index = sparse_quantize(points, voxel)
    keys, first = _brute_quantize(points, voxel)
    assert isinstance(coords, np.ndarray) and coords.dtype == np.int32
    assert [tuple(r) for r in coords.tolist()] == keys
    assert index.tolist() == first
    t_coords, t_index = sparse_quantize(torch.from_numpy(points), voxel)
    assert isinstance(t_coords, torch.Tensor)
    assert np.array_equal(t_coords.numpy(), coords) and np.array_equal(t_index.numpy(), index)


def test_sparse_quantize_edge_cases_and_errors() -> None:
    coords, index = sparse_quantize(np.zeros((0, 3)), 0.1)
    assert coords.shape == (0, 3) and index.shape == (0,)
    coords, _ = sparse_quantize(np.array([[-0.01, 0.0, 0.99]]), 1.0)
    assert coords.tolist() == [[-1, 0, 0]]
    with pytest.raises(SparseTensorError, match=r"\(N, 3\)"):
        sparse_quantize(np.zeros((4, 4)), 0.1)
    with pytest.raises(SparseTensorError, match="NaN"):
        sparse_quantize(np.array([[np.nan, 0, 0]]), 0.1)
    with pytest.raises(SparseTensorError, match="voxel_size"):
        sparse_quantize(np.zeros((2, 3)), 0.0)
    with pytest.raises(SparseTensorError, match="int32"):
        sparse_quantize(np.array([[1e12, 0, 0]]), 0.1)


def test_collate_batches_clouds_with_ones_or_given_features() -> None:
    rng = np.random.default_rng(1)
    clouds = [rng.uniform(-3, 3, (n, 3)) for n in (200, 50, 120)]
    x = collate(clouds, 0.5)
    assert x.batch_size == 3 and x.feats.dtype == torch.float32
    assert torch.equal(x.feats, torch.ones(len(x), 1))
    for b, cloud in enumerate(clouds):
        own = x.coords[x.coords[:, 0] == b, 1:]
        assert np.array_equal(own.numpy(), sparse_quantize(cloud, 0.5)[0])
    intensity = [np.arange(c.shape[0], dtype=np.float64)[:, None] * 1.0 for c in clouds]
    y = collate(clouds, 0.5, intensity, dtype=torch.float64)
    for b, cloud in enumerate(clouds):
        _, index = sparse_quantize(cloud, 0.5)
        assert torch.equal(y.feats[y.coords[:, 0] == b, 0], torch.from_numpy(index).double())


def test_collate_errors() -> None:
    cloud = np.zeros((3, 3))
    with pytest.raises(SparseTensorError, match="at least one"):
        collate([], 0.1)
    with pytest.raises(SparseTensorError, match="cloud 1 has no points"):
        collate([cloud, np.zeros((0, 3))], 0.1)
    with pytest.raises(SparseTensorError, match="cloud 0"):
        collate([np.zeros((3, 2))], 0.1)
    with pytest.raises(SparseTensorError, match="feature arrays"):
        collate([cloud], 0.1, [np.zeros((3, 1)), np.zeros((3, 1))])
    with pytest.raises(SparseTensorError, match="features 0"):
        collate([cloud], 0.1, [np.zeros((2, 1))])
    with pytest.raises(SparseTensorError, match="channels"):
        collate([cloud, cloud], 0.1, [np.zeros((3, 1)), np.zeros((3, 2))])


# --------------------------------------------------------------------------- map plans


def _small_net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(
        Conv3d(4, 8, 3), Conv3d(8, 8, 2, stride=2), Conv3d(8, 16, 3, algorithm="pairs")
    ).double()


def test_a_map_plan_builds_the_same_maps_first_with_the_same_results() -> None:
    net = _small_net()
    first = make(0)
    net(first)
    plan = first.manager.map_plan()
    assert [key for key, _ in plan.entries] == [(1, 1, 3), (1, 2, 2), (2, 2, 3)]
    assert plan.entries[2][1]  # the per-offset pass derived the stride-2 map's pairs
    other = make(1, counts=(40, 10))
    prepared = SparseTensor(other.coords, other.feats)
    prepared.manager.build_maps(plan)
    assert prepared.manager.num_maps() == 3
    assert prepared.manager.kernel_map(2, 2, 3).has_pairs
    out = net(prepared)
    assert prepared.manager.num_maps() == 3  # the forward built nothing more
    assert torch.equal(out.feats, net(other).feats)
    assert prepared.manager.map_plan() == other.manager.map_plan()


def test_a_plan_from_another_input_stride_stops_quietly() -> None:
    x = make(2)
    x.manager.build_maps(MapPlan((((2, 4, 2), False), ((1, 1, 3), True))))
    assert x.manager.num_maps() == 0
    x.manager.build_maps(MapPlan())
    assert x.manager.num_maps() == 0
