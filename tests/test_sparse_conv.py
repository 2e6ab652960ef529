"""Sparse convolutions against dense float64 references (F.conv3d / F.conv_transpose3d).

A dense convolution over a grid that is zero outside the active voxels, read at the
output voxels, is exactly what a sparse convolution with MinkowskiEngine semantics
computes; so outputs and gradients must agree to rounding.
"""

from __future__ import annotations

import itertools

import pytest
import torch
import torch.nn.functional as F

from vinelpr.sparse import (
    BatchNorm,
    Conv3d,
    ConvTranspose3d,
    ReLU,
    SparseTensor,
    SparseTensorError,
    cat,
    functional,
    global_avg_pool,
)
from vinelpr.sparse.functional import conv_slots, sparse_conv
from vinelpr.sparse.kernel_map import build_kernel_map, build_parent_map, kernel_offsets

DT = torch.float64


def random_coords(
    seed: int, counts: tuple[int, ...], extent: int = 9, stride: int = 1, origin: int = -4
) -> torch.Tensor:
    """Unique random voxels per batch item, multiples of ``stride``, rows shuffled."""
    gen = torch.Generator().manual_seed(seed)
    parts = []
    for b, n in enumerate(counts):
        xyz = torch.unique(torch.randint(0, extent, (n, 3), generator=gen), dim=0)
        xyz = (xyz + origin) * stride
        parts.append(torch.cat([torch.full((xyz.shape[0], 1), b), xyz], 1))
    coords = torch.cat(parts)
    return coords[torch.randperm(coords.shape[0], generator=gen)].int()


def expected_coarse(coords: torch.Tensor, coarse_stride: int) -> set[tuple[int, ...]]:
    """floor(c / coarse_stride) * coarse_stride, as a set of rows (independent of the engine)."""
    rows = set()
    for b, x, y, z in coords.tolist():
        rows.add((b, *(coarse_stride * (v // coarse_stride) for v in (x, y, z))))
    return rows


def _scatter_dense(coords: torch.Tensor, feats: torch.Tensor, lo, unit: int, size: int, nb: int):
    idx = (coords[:, 1:].long() - lo) // unit
    assert int(idx.min()) >= 0 and int(idx.max()) < size
    dense = feats.new_zeros((nb, size, size, size, feats.shape[1]))
    dense = dense.index_put((coords[:, 0].long(), idx[:, 0], idx[:, 1], idx[:, 2]), feats)
    return dense.permute(0, 4, 1, 2, 3)


def _read_dense(dense: torch.Tensor, coords: torch.Tensor, lo, unit: int) -> torch.Tensor:
    idx = (coords[:, 1:].long() - lo) // unit
    return dense.permute(0, 2, 3, 4, 1)[coords[:, 0].long(), idx[:, 0], idx[:, 1], idx[:, 2]]


def _padding(k: int) -> int:
    return k // 2 if k % 2 else 0


def dense_conv(coords, feats, weight, k, t, s, out_coords):
    """Reference of Conv3d(k, stride t) on input stride s, read at ``out_coords``."""
    st = s * t
    lo = torch.div(coords[:, 1:].long().min(0).values, st, rounding_mode="floor") * st - st * k
    size = int(((coords[:, 1:].long() - lo) // s).max()) + 2 * k + t
    nb = int(max(coords[:, 0].max(), out_coords[:, 0].max())) + 1
    dense = _scatter_dense(coords, feats, lo, s, size, nb)
    c_in, c_out = weight.shape[1], weight.shape[2]
    w = weight.reshape(k, k, k, c_in, c_out).permute(4, 3, 0, 1, 2)
    out = F.conv3d(dense, w, stride=t, padding=_padding(k))
    return _read_dense(out, out_coords, lo, st)


def dense_conv_transpose(coords, feats, weight, k, t, s_out, out_coords):
    """Reference of ConvTranspose3d(k, stride t) from stride s_out * t onto ``out_coords``."""
    big = s_out * t
    both = torch.cat([coords[:, 1:], out_coords[:, 1:]]).long()
    lo = torch.div(both.min(0).values, big, rounding_mode="floor") * big - big * k
    size = int(((both - lo) // big).max()) + k + 3
    nb = int(max(coords[:, 0].max(), out_coords[:, 0].max())) + 1
    dense = _scatter_dense(coords, feats, lo, big, size, nb)
    c_in, c_out = weight.shape[1], weight.shape[2]
    w = weight.reshape(k, k, k, c_in, c_out).permute(3, 4, 0, 1, 2)
    out = F.conv_transpose3d(dense, w, stride=t, padding=_padding(k))
    return _read_dense(out, out_coords, lo, s_out)


def check_against(sparse_fn, dense_fn, feats, weight, atol=1e-10):
    """Compare outputs and the gradients of a random linear loss w.r.t. feats and weight.

    ``sparse_fn(feats)`` runs the engine (whose parameter is ``weight``);
    ``dense_fn(feats, weight)`` the dense reference.
    """
    feats = feats.clone().requires_grad_(True)
    out = sparse_fn(feats)
    ref = dense_fn(feats, weight)
    assert out.shape == ref.shape
    torch.testing.assert_close(out, ref, atol=atol, rtol=1e-9)
    probe = torch.randn(out.shape, dtype=DT, generator=torch.Generator().manual_seed(7))
    g_sparse = torch.autograd.grad((out * probe).sum(), (feats, weight))
    g_dense = torch.autograd.grad((ref * probe).sum(), (feats, weight))
    for a, b in zip(g_sparse, g_dense, strict=True):
        torch.testing.assert_close(a, b, atol=atol, rtol=1e-9)


def feats_for(n: int, c: int, seed: int) -> torch.Tensor:
    return torch.randn(n, c, dtype=DT, generator=torch.Generator().manual_seed(seed))


# --------------------------------------------------------------------------- convolutions


@pytest.mark.parametrize("k", [1, 2, 3, 5])
@pytest.mark.parametrize("s", [1, 2, 4])
@pytest.mark.parametrize("algorithm", ["pairs", "im2col", "col2im"])
def test_stride_one_conv_matches_dense(k: int, s: int, algorithm: str) -> None:
    coords = random_coords(10 * k + s, (120, 60, 90), stride=s)
    x = SparseTensor(coords, feats_for(coords.shape[0], 3, k), stride=s)
    conv = Conv3d(3, 4, k, algorithm=algorithm).double()

    def sparse_fn(f):
        y = conv(x.replace(f))
        assert y.stride == s and y.manager is x.manager
        assert torch.equal(y.coords, coords)
        return y.feats

    def dense_fn(f, w):
        return dense_conv(coords, f, w, k, 1, s, coords)

    check_against(sparse_fn, dense_fn, x.feats, conv.weight)


@pytest.mark.parametrize("c_in", [1, 3])
def test_gathering_every_offset_from_a_feature_volume_skips_the_table(c_in: int) -> None:
    """A forward that gathers every offset of a densely looked-up map reads the features
    from a volume and leaves the neighbour table unbuilt; the outputs equal the dense
    reference and the table-based forward bit for bit, and the backward builds the table
    when it needs it."""
    coords = random_coords(77 + c_in, (150, 90), extent=10, origin=-5)
    x = SparseTensor(coords, feats_for(coords.shape[0], c_in, 0))
    conv = Conv3d(c_in, 6, 5, algorithm="im2col").double()
    with torch.no_grad():
        y = conv(x).feats
    kmap = x.manager.kernel_map(1, 1, 5)
    assert kmap.lookup is not None  # the table was never built
    torch.testing.assert_close(y, dense_conv(coords, x.feats, conv.weight, 5, 1, 1, coords))
    kmap.table("b")  # build it: the same forward now gathers through the table
    assert kmap.lookup is None
    with torch.no_grad():
        assert torch.equal(conv(x).feats, y)
    fresh = SparseTensor(coords, x.feats)
    check_against(
        lambda f: conv(fresh.replace(f)).feats,
        lambda f, w: dense_conv(coords, f, w, 5, 1, 1, coords),
        x.feats,
        conv.weight,
    )


@pytest.mark.parametrize("dense_limit", [0, 1 << 24])
def test_searchsorted_and_dense_lookup_agree_with_dense(dense_limit: int) -> None:
    coords = random_coords(3, (150, 100), extent=10, stride=2)
    x = SparseTensor(coords, feats_for(coords.shape[0], 5, 1), stride=2, dense_limit=dense_limit)
    conv = Conv3d(5, 6, 3).double()
    check_against(
        lambda f: conv(x.replace(f)).feats,
        lambda f, w: dense_conv(coords, f, w, 3, 1, 2, coords),
        x.feats,
        conv.weight,
    )


@pytest.mark.parametrize(
    ("k", "t", "algorithm"),
    [
        (2, 2, "slots"),
        (2, 2, "pairs"),
        (2, 2, "im2col"),
        (3, 2, "pairs"),
        (3, 2, "col2im"),
        (1, 2, "pairs"),
        (2, 4, "pairs"),
        (4, 4, "slots"),
        (5, 2, "im2col"),
    ],
)
@pytest.mark.parametrize("s", [1, 2])
def test_strided_conv_matches_dense(k: int, t: int, algorithm: str, s: int) -> None:
    coords = random_coords(k * 7 + t + s, (110, 70, 40), extent=10, stride=s)
    x = SparseTensor(coords, feats_for(coords.shape[0], 3, t), stride=s)
    conv = Conv3d(3, 4, k, stride=t, algorithm=algorithm).double()
    y = conv(x)
    assert y.stride == s * t
    assert {tuple(r) for r in y.coords.tolist()} == expected_coarse(coords, s * t)
    assert len(y) == len(expected_coarse(coords, s * t))
    out_coords = y.coords
    check_against(
        lambda f: conv(x.replace(f)).feats,
        lambda f, w: dense_conv(coords, f, w, k, t, s, out_coords),
        x.feats,
        conv.weight,
    )


@pytest.mark.parametrize(
    ("k", "t", "algorithm"),
    [
        (2, 2, "slots"),
        (2, 2, "pairs"),
        (2, 2, "im2col"),
        (3, 2, "pairs"),
        (3, 2, "col2im"),
        (4, 4, "auto"),
    ],
)
@pytest.mark.parametrize("s", [1, 2])
def test_transposed_conv_onto_origin_matches_dense(k: int, t: int, algorithm: str, s: int) -> None:
    fine = random_coords(k + 5 * t + s, (120, 50, 80), extent=10, stride=s)
    x_fine = SparseTensor(fine, feats_for(fine.shape[0], 2, 0), stride=s)
    coarse = Conv3d(2, 3, k, stride=t).double()(x_fine)
    x = coarse.replace(feats_for(len(coarse), 3, 1))
    up = ConvTranspose3d(3, 4, k, stride=t, algorithm=algorithm).double()
    y = up(x)
    assert y.stride == s and torch.equal(y.coords, fine)
    check_against(
        lambda f: up(x.replace(f)).feats,
        lambda f, w: dense_conv_transpose(x.coords, f, w, k, t, s, fine),
        x.feats,
        up.weight,
    )


@pytest.mark.parametrize(("k", "t"), [(2, 2), (3, 2)])
@pytest.mark.parametrize("shared", [True, False])
def test_transposed_conv_onto_given_target_matches_dense(k: int, t: int, shared: bool) -> None:
    """Onto an arbitrary fine set: voxels whose parent is missing receive zeros."""
    fine = random_coords(11 + k, (100, 90), extent=10, stride=1)
    x_fine = SparseTensor(fine, feats_for(fine.shape[0], 2, 0))
    x = Conv3d(2, 3, k, stride=t).double()(x_fine)
    x = x.replace(feats_for(len(x), 3, 2))
    target_coords = random_coords(99, (140, 120), extent=12, stride=1, origin=-6)
    if shared:
        target = SparseTensor.from_manager(
            feats_for(fine.shape[0], 1, 3), x.manager, 1
        )  # the manager's own stride-1 set
        target_coords = fine
    else:
        target = SparseTensor(target_coords, feats_for(target_coords.shape[0], 1, 3))
    up = ConvTranspose3d(3, 4, k, stride=t).double()
    y = up(x, target)
    assert torch.equal(y.coords, target_coords) and y.manager is target.manager
    check_against(
        lambda f: up(x.replace(f), target).feats,
        lambda f, w: dense_conv_transpose(x.coords, f, w, k, t, 1, target_coords),
        x.feats,
        up.weight,
    )
    if not shared:  # some target voxels have no parent in x: their output is exactly 0
        parents = {(b, *(2 * (v // 2) for v in r)) for b, *r in target_coords.tolist()}
        assert len(parents - {tuple(r) for r in x.coords.tolist()}) > 0


def test_bias_is_added_per_channel() -> None:
    coords = random_coords(1, (40,))
    x = SparseTensor(coords, feats_for(coords.shape[0], 2, 0))
    conv = Conv3d(2, 3, 3, bias=True).double()
    ref = dense_conv(coords, x.feats, conv.weight, 3, 1, 1, coords) + conv.bias
    torch.testing.assert_close(conv(x).feats, ref)


# --------------------------------------------------------------------------- autograd


def _tiny(seed: int = 0, stride: int = 1) -> torch.Tensor:
    return random_coords(seed, (14, 9), extent=4, stride=stride, origin=-2)


# forward and backward plans: all per offset, all gathered, the two mixed, and subsets
MODE_PAIRS = [
    ("pairs", "pairs"),
    ("gather", "gather"),
    ("pairs", "gather"),
    ("gather", "pairs"),
    ((1, 4, 5, 7, 10, 20), (0, 2, 3, 6, 22)),
    ("col2im", "pairs"),
    ("col2im", (0, 2, 3, 6, 22)),
]


@pytest.mark.parametrize("modes", MODE_PAIRS)
@pytest.mark.parametrize(
    ("k", "same", "transposed"), [(3, True, False), (2, False, True), (3, False, True)]
)
def test_gradcheck_stride_one(modes, k: int, same: bool, transposed: bool) -> None:
    coords = _tiny()
    kmap = build_kernel_map(coords, coords, 1, kernel_offsets(k), same=same)
    feats = feats_for(coords.shape[0], 2, 1).requires_grad_(True)
    weight = feats_for(k**3 * 2, 3, 2).view(k**3, 2, 3).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda f, w: sparse_conv(f, w, kmap, transposed, *modes), (feats, weight)
    )


@pytest.mark.parametrize("modes", MODE_PAIRS)
@pytest.mark.parametrize("transposed", [False, True])
def test_gradcheck_strided_maps(modes, transposed: bool) -> None:
    coords = _tiny(1)
    pmap, coarse = build_parent_map(coords, 1, 2)
    n_in = coarse.shape[0] if transposed else coords.shape[0]
    feats = feats_for(n_in, 2, 1).requires_grad_(True)
    weight = feats_for(16, 3, 2).view(8, 2, 3).requires_grad_(True)
    args = (feats, weight)
    kmap = pmap.kernel_map()
    assert torch.autograd.gradcheck(lambda f, w: sparse_conv(f, w, kmap, transposed, *modes), args)
    k3 = build_kernel_map(coords, coarse, 1, kernel_offsets(3))
    feats3 = feats_for(n_in, 2, 4).requires_grad_(True)
    weight3 = feats_for(54, 3, 5).view(27, 2, 3).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda f, w: sparse_conv(f, w, k3, transposed, *modes), (feats3, weight3)
    )


@pytest.mark.parametrize("transposed", [False, True])
def test_gradcheck_slots(transposed: bool) -> None:
    coords = _tiny(1)
    pmap, coarse = build_parent_map(coords, 1, 2)
    n_in = coarse.shape[0] if transposed else coords.shape[0]
    feats = feats_for(n_in, 2, 1).requires_grad_(True)
    weight = feats_for(16, 3, 2).view(8, 2, 3).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda f, w: conv_slots(f, w, pmap, transposed), (feats, weight)
    )


@pytest.mark.parametrize("modes", MODE_PAIRS)
@pytest.mark.parametrize(("c_in", "c_out"), [(1, 3), (3, 2)])
def test_single_gradients_match_dense(modes, c_in: int, c_out: int) -> None:
    """Input gradient alone and weight gradient alone (each skips work for the other)."""
    coords = random_coords(2, (40, 30), extent=6, origin=-3)
    kmap = build_kernel_map(coords, coords, 1, kernel_offsets(3), same=True)
    feats = feats_for(coords.shape[0], c_in, 0)
    weight = feats_for(27 * c_in, c_out, 1).view(27, c_in, c_out)
    probe = feats_for(coords.shape[0], c_out, 2)
    for wanted in ("x", "w"):
        f = feats.clone().requires_grad_(wanted == "x")
        w = weight.clone().requires_grad_(wanted == "w")
        leaf = f if wanted == "x" else w
        (g,) = torch.autograd.grad((sparse_conv(f, w, kmap, False, *modes) * probe).sum(), leaf)
        ref = dense_conv(coords, f, w, 3, 1, 1, coords)
        (g_ref,) = torch.autograd.grad((ref * probe).sum(), leaf)
        torch.testing.assert_close(g, g_ref)


@pytest.mark.parametrize(
    ("modes", "c_in", "c_out"),
    [
        (MODE_PAIRS[0], 3, 2),
        (MODE_PAIRS[1], 1, 3),
        (MODE_PAIRS[4], 2, 5),
        (MODE_PAIRS[4], 3, 2),
        (MODE_PAIRS[5], 3, 2),
    ],
)
def test_blocked_arithmetic_matches_dense(monkeypatch, modes, c_in: int, c_out: int) -> None:
    """Tiny blocks: every block boundary and scratch-buffer reuse path is taken."""
    monkeypatch.setattr(functional, "BLOCK_BYTES", 64)
    monkeypatch.setattr(functional, "PAIR_BLOCK_BYTES", 64)
    monkeypatch.setattr(functional, "JOINED_MAX_BYTES", 0)  # per-offset, block by block
    monkeypatch.setattr(functional, "MIN_BLOCK_ROWS", 5)
    shuffled = random_coords(21, (45, 30), extent=6, origin=-3)
    ordered = torch.unique(shuffled, dim=0)  # rows sorted: the block-major path
    for coords, k, same in itertools.product((shuffled, ordered), (3, 2), (True, False)):
        if same and k % 2 == 0:
            continue
        kmap = build_kernel_map(coords, coords, 1, kernel_offsets(k), same=same)
        weight = feats_for(k**3 * c_in, c_out, 1).view(k**3, c_in, c_out).requires_grad_(True)
        check_against(
            lambda f, kmap=kmap, weight=weight: sparse_conv(f, weight, kmap, False, *modes),
            lambda f, w, k=k, coords=coords: dense_conv(coords, f, w, k, 1, 1, coords),
            feats_for(coords.shape[0], c_in, 0),
            weight,
        )
    fine = ordered
    coarse = Conv3d(1, 1, 3, stride=2)(SparseTensor(fine, torch.ones(fine.shape[0], 1))).coords
    kmap = build_kernel_map(fine, coarse, 1, kernel_offsets(3))
    weight = feats_for(27 * c_in, c_out, 1).view(27, c_in, c_out).requires_grad_(True)
    check_against(
        lambda f: sparse_conv(f, weight, kmap, True, *modes),
        lambda f, w: dense_conv_transpose(coarse, f, w, 3, 2, 1, fine),
        feats_for(coarse.shape[0], c_in, 0),
        weight,
    )


@pytest.mark.parametrize("transposed", [False, True])
def test_joined_offsets_match_per_offset_operations_and_are_deterministic(
    monkeypatch, transposed: bool
) -> None:
    """Small maps gather and scatter all offsets at once on CPUs: in float32 the result
    matches one gather and one scatter per offset, and repeats bit for bit at 1 and 2
    threads (colliding rows are added in index order)."""
    fine = torch.unique(random_coords(9, (400, 300), extent=10, origin=-5), dim=0)
    coarse = Conv3d(1, 1, 3, stride=2)(SparseTensor(fine, torch.ones(fine.shape[0], 1))).coords
    kmap = build_kernel_map(fine, coarse, 1, kernel_offsets(3))
    n_in = coarse.shape[0] if transposed else fine.shape[0]
    gen = torch.Generator().manual_seed(0)
    feats = torch.randn(n_in, 6, generator=gen)
    weight = torch.randn(27, 6, 5, generator=gen)
    probe = torch.randn(fine.shape[0] if transposed else coarse.shape[0], 5, generator=gen)

    def run(joined_bytes: int, threads: int) -> tuple[torch.Tensor, ...]:
        monkeypatch.setattr(functional, "JOINED_MAX_BYTES", joined_bytes)
        before = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            f, w = feats.clone().requires_grad_(True), weight.clone().requires_grad_(True)
            out = sparse_conv(f, w, kmap, transposed, "pairs", "pairs")
            (out * probe).sum().backward()
        finally:
            torch.set_num_threads(before)
        return out.detach(), f.grad, w.grad

    per_offset = run(0, 2)
    joined = run(1 << 30, 2)
    for a, b in zip(per_offset, joined, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)
    for again in (run(1 << 30, 2), run(1 << 30, 1)):
        for a, b in zip(joined, again, strict=True):
            assert torch.equal(a, b)


@pytest.mark.parametrize("algorithm", ["auto", "pairs", "im2col"])
def test_backward_saves_only_the_input_and_the_weight(algorithm: str) -> None:
    coords = random_coords(22, (120, 80), extent=8)
    x = SparseTensor(coords, feats_for(coords.shape[0], 8, 0).requires_grad_(True))
    conv = Conv3d(8, 16, 3, algorithm=algorithm).double()
    x.manager.kernel_map(1, 1, 3)  # the map is cached state, not a saved activation
    saved: list[int] = []

    def pack(t: torch.Tensor) -> torch.Tensor:
        saved.append(t.numel())
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        y = conv(x)
    assert sum(saved) == x.feats.numel() + conv.weight.numel()
    y.feats.sum().backward()
    assert x.feats.grad is not None and conv.weight.grad is not None


def test_auto_computes_wide_to_narrow_forwards_products_first_on_two_threads() -> None:
    """The dispatch rule of the col2im forward, and its result against per-offset pairs."""
    from vinelpr.sparse import dispatch

    coords = torch.unique(random_coords(5, (3000, 2000), extent=14, origin=-7), dim=0)
    kmap = build_kernel_map(coords, coords, 1, kernel_offsets(3), same=True)
    assert kmap.n_a >= dispatch.GATHER_MIN_ROWS
    assert kmap.num_pairs >= dispatch.COL2IM_MIN_DENSITY * kmap.n_a * 27
    wide = torch.randn(kmap.n_a, 16, generator=torch.Generator().manual_seed(0))
    weight = torch.randn(27, 16, 4, generator=torch.Generator().manual_seed(1))
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert dispatch.products_first(kmap, 16, 4, False, wide)
        assert not dispatch.products_first(kmap, 4, 16, False, wide[:, :4])  # narrow input
        auto = dispatch.convolve(wide, weight, kmap, "auto", transposed=False)
        torch.set_num_threads(1)
        assert not dispatch.products_first(kmap, 16, 4, False, wide)
    finally:
        torch.set_num_threads(before)
    pairs = dispatch.convolve(wide, weight, kmap, "pairs", transposed=False)
    torch.testing.assert_close(auto, pairs, rtol=1e-5, atol=1e-5)
    sparse_kmap = build_kernel_map(coords[::7], coords[::7], 1, kernel_offsets(3), same=True)
    torch.set_num_threads(2)
    try:  # too few rows
        assert not dispatch.products_first(sparse_kmap, 16, 4, False, wide)
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="forward only"):
        sparse_conv(wide, weight, kmap, False, "pairs", "col2im")


# --------------------------------------------------------------------------- properties


class _SmallNet(torch.nn.Module):
    """Encoder-decoder exercising every map type: k5, k3, k2 s2, k3 s2, transposed, cat."""

    def __init__(self) -> None:
        super().__init__()
        self.conv0 = Conv3d(1, 4, 5)
        self.down1 = Conv3d(4, 6, 2, stride=2)
        self.block1 = Conv3d(6, 6, 3)
        self.down2 = Conv3d(6, 8, 3, stride=2)
        self.up2 = ConvTranspose3d(8, 6, 3, stride=2)
        self.up1 = ConvTranspose3d(12, 5, 2, stride=2)
        self.relu = ReLU()

    def forward(self, x: SparseTensor) -> tuple[SparseTensor, torch.Tensor]:
        x0 = self.relu(self.conv0(x))
        x1 = self.relu(self.block1(self.down1(x0)))
        x2 = self.relu(self.down2(x1))
        y1 = cat(self.up2(x2), x1)
        y0 = self.up1(y1)
        return y0, global_avg_pool(y0)


def _rows(t: SparseTensor) -> dict[tuple[int, ...], torch.Tensor]:
    return {tuple(c): f for c, f in zip(t.coords.tolist(), t.feats, strict=True)}


def test_batch_item_alone_equals_item_in_batch() -> None:
    torch.manual_seed(0)
    net = _SmallNet().double()
    coords = random_coords(5, (150, 110, 130), extent=12, origin=-6)
    x = SparseTensor(coords, torch.ones(coords.shape[0], 1, dtype=DT))
    y, pooled = net(x)
    for b in range(3):
        own = coords[coords[:, 0] == b].clone()
        own[:, 0] = 0
        y_b, pooled_b = net(SparseTensor(own, torch.ones(own.shape[0], 1, dtype=DT)))
        torch.testing.assert_close(pooled_b[0], pooled[b])
        in_batch = {(0, *k[1:]): v for k, v in _rows(y).items() if k[0] == b}
        alone = _rows(y_b)
        assert in_batch.keys() == alone.keys()
        for key, value in alone.items():
            torch.testing.assert_close(value, in_batch[key])


def test_translation_by_multiples_of_the_stride_is_equivariant() -> None:
    torch.manual_seed(1)
    net = _SmallNet().double()
    coords = random_coords(6, (160, 120), extent=12, origin=-6)
    feats = feats_for(coords.shape[0], 1, 3)
    y, pooled = net(SparseTensor(coords, feats))
    shift = torch.tensor([0, 4 * 3, -4 * 5, 4 * 7], dtype=torch.int32)  # multiples of 4
    y_s, pooled_s = net(SparseTensor(coords + shift, feats))
    torch.testing.assert_close(pooled_s, pooled)
    shifted = {tuple(k): v for k, v in _rows(y_s).items()}
    for key, value in _rows(y).items():
        moved = tuple(int(a + b) for a, b in zip(key, shift.tolist(), strict=True))
        torch.testing.assert_close(shifted[moved], value)


def test_translation_by_a_non_multiple_changes_the_result() -> None:
    """Control for the test above: a shift by 1 regroups the stride-2 cells."""
    torch.manual_seed(1)
    net = _SmallNet().double()
    coords = random_coords(6, (160, 120), extent=12, origin=-6)
    feats = feats_for(coords.shape[0], 1, 3)
    _, pooled = net(SparseTensor(coords, feats))
    shift = torch.tensor([0, 1, 0, 0], dtype=torch.int32)
    _, pooled_s = net(SparseTensor(coords + shift, feats))
    assert not torch.allclose(pooled_s, pooled)


def test_results_are_reproducible_and_thread_count_independent() -> None:
    torch.manual_seed(2)
    net = _SmallNet()
    coords = random_coords(8, (200, 150), extent=14, origin=-7)

    def run() -> tuple[torch.Tensor, ...]:
        feats = torch.ones(coords.shape[0], 1).requires_grad_(True)
        y, pooled = net(SparseTensor(coords, feats))
        (y.feats.square().sum() + pooled.sum()).backward()
        grads = tuple(p.grad.clone() for p in net.parameters())
        net.zero_grad()
        return (y.feats.detach(), feats.grad, *grads)

    first, second = run(), run()
    for a, b in zip(first, second, strict=True):
        assert torch.equal(a, b)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        single = run()
    finally:
        torch.set_num_threads(threads)
    for a, b in zip(first, single, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_layers_of_one_forward_share_kernel_maps() -> None:
    coords = random_coords(9, (80, 60))
    x = SparseTensor(coords, torch.ones(coords.shape[0], 1))
    a = Conv3d(1, 4, 3)(x)
    b = Conv3d(4, 4, 3)(a)
    assert x.manager.num_maps() == 1
    down = Conv3d(4, 4, 2, stride=2)(b)
    Conv3d(4, 4, 3)(down)
    assert x.manager.num_maps() == 3
    up = ConvTranspose3d(4, 4, 2, stride=2)(down)  # reuses the downsampling map
    assert x.manager.num_maps() == 3
    assert up.manager is x.manager and torch.equal(up.coords, coords)


def test_bad_inputs_raise_clear_errors() -> None:
    coords = random_coords(4, (30,))
    x = SparseTensor(coords, torch.ones(coords.shape[0], 2))
    with pytest.raises(SparseTensorError, match="input channels"):
        Conv3d(3, 4, 3)(x)
    with pytest.raises(SparseTensorError, match="not downsampled"):
        ConvTranspose3d(2, 2)(SparseTensor(coords * 2, torch.ones(coords.shape[0], 2), stride=2))
    with pytest.raises(SparseTensorError, match="target has tensor stride"):
        ConvTranspose3d(2, 2)(Conv3d(2, 2, 2, stride=2)(x), Conv3d(2, 2, 2, stride=2)(x))
    with pytest.raises(SparseTensorError, match="slots"):
        Conv3d(2, 2, 3, algorithm="slots")
    with pytest.raises(SparseTensorError, match="algorithm"):
        Conv3d(2, 2, 3, algorithm="fft")
    with pytest.raises(SparseTensorError, match="kernel_size"):
        Conv3d(2, 2, 0)


def test_norm_and_activation_modules_act_per_voxel() -> None:
    coords = random_coords(12, (50, 40))
    feats = feats_for(coords.shape[0], 4, 0)
    x = SparseTensor(coords, feats)
    bn = BatchNorm(4).double()
    torch.testing.assert_close(
        bn(x).feats, (feats - feats.mean(0)) / (feats.var(0, False) + 1e-5).sqrt()
    )
    assert bn(x).manager is x.manager


# --------------------------------------------------------------------------- GPU


def _cuda_available() -> bool:
    return torch.cuda.is_available()


@pytest.mark.gpu
@pytest.mark.skipif(not _cuda_available(), reason="CUDA is not available")
def test_cuda_matches_cpu_forward_and_backward() -> None:
    torch.manual_seed(3)
    net = _SmallNet().double()
    coords = random_coords(13, (300, 250, 200), extent=16, origin=-8)
    feats = feats_for(coords.shape[0], 1, 0)
    results = []
    for device in ("cpu", "cuda"):
        net.to(device).zero_grad()
        f = feats.to(device).requires_grad_(True)
        y, pooled = net(SparseTensor(coords.to(device), f))
        (y.feats.square().sum() + pooled.sum()).backward()
        results.append(
            [y.feats.detach().cpu(), f.grad.cpu()] + [p.grad.cpu() for p in net.parameters()]
        )
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b, atol=1e-9, rtol=1e-9)


@pytest.mark.gpu
@pytest.mark.skipif(not _cuda_available(), reason="CUDA is not available")
@pytest.mark.parametrize("k", [1, 2, 3, 5])
def test_cuda_conv_matches_dense(k: int) -> None:
    coords = random_coords(20 + k, (200, 150), extent=10).cuda()
    x = SparseTensor(coords, feats_for(coords.shape[0], 3, k).cuda())
    conv = Conv3d(3, 4, k).double().cuda()
    check_against(
        lambda f: conv(x.replace(f)).feats,
        lambda f, w: dense_conv(coords, f, w, k, 1, 1, coords),
        x.feats,
        conv.weight,
    )


# --------------------------------------------------------------------------- workers


@pytest.mark.parametrize("algorithm", ["auto", "pairs", "im2col", "col2im"])
def test_two_product_workers_give_bit_identical_outputs(
    monkeypatch, algorithm: str, product_kernel: str
) -> None:
    from vinelpr.sparse import workers

    monkeypatch.setattr(workers, "MIN_SPLIT_WORK", 0)  # split even these small layers
    splits = []
    real_run_split = workers.run_split

    def counting(run, items, work):
        splits.append(len(items))
        return real_run_split(run, items, work)

    monkeypatch.setattr("vinelpr.sparse.functional.run_split", counting)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        # enough voxels for several im2col blocks (about 2,500 output rows each here)
        coords = random_coords(31, (4000, 2500), extent=20)
        x = SparseTensor(coords, feats_for(coords.shape[0], 8, 1).float())
        convs = [Conv3d(8, 24, 3, algorithm=algorithm), Conv3d(8, 16, 2, stride=2)]
        with torch.inference_mode():
            serial = [conv(x).feats for conv in convs]
            workers.set_product_workers(2)
            split = [conv(x).feats for conv in convs]
        assert workers.product_workers() == 2
        for a, b in zip(serial, split, strict=True):
            assert torch.equal(a, b)
        assert any(count >= 2 for count in splits)
    finally:
        workers.set_product_workers(1)
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="1 or 2"):
        workers.set_product_workers(3)


def _one_worker_then_two(run, between=lambda: None):
    """``run()`` in inference mode on one torch thread with one product worker, then
    ``between()``, then ``run()`` with two product workers: both outputs."""
    from vinelpr.sparse import workers

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.inference_mode():
            serial = run()
            between()
            workers.set_product_workers(2)
            split = run()
    finally:
        workers.set_product_workers(1)
        torch.set_num_threads(before)
    return serial, split


@pytest.mark.parametrize("transposed", [False, True])
def test_per_offset_forward_splits_its_output_blocks_over_two_workers(
    monkeypatch, transposed: bool
) -> None:
    """Two product workers take one half of the output blocks each: the outputs equal the
    dense reference and, bit for bit, one worker's. Outputs whose pairs are not in block
    order (here the shuffled side of a transposed map) stay on one thread."""
    from vinelpr.sparse import workers

    monkeypatch.setattr(workers, "MIN_SPLIT_WORK", 0)
    monkeypatch.setattr(functional, "JOINED_MAX_BYTES", 0)  # per-offset, block by block
    groups = []
    real_run_split = workers.run_split

    def counting(run, items, work):
        if run.__name__ == "blocks":
            groups.append(len(items))
        return real_run_split(run, items, work)

    monkeypatch.setattr("vinelpr.sparse.functional.run_split", counting)
    coords = random_coords(41, (600, 400), extent=12, origin=-6)  # rows in random order
    kmap = build_kernel_map(coords, coords, 1, kernel_offsets(3), same=True)
    feats = feats_for(coords.shape[0], 6, 0)
    weight = feats_for(27 * 6, 5, 1).view(27, 6, 5)
    serial, split = _one_worker_then_two(
        lambda: sparse_conv(feats, weight, kmap, transposed, "pairs", "pairs"), groups.clear
    )
    assert groups == [1 if transposed else 2]
    assert torch.equal(serial, split)
    # transposed over a submanifold map: the convolution with the mirrored kernel
    reference_weight = weight.flip(0) if transposed else weight
    torch.testing.assert_close(split, dense_conv(coords, feats, reference_weight, 3, 1, 1, coords))


@pytest.mark.parametrize(
    ("dtype", "c_in", "c_out"), [(torch.float64, 6, 5), (torch.float32, 64, 64)]
)
def test_the_centre_product_shares_the_joined_split_with_the_offsets(
    monkeypatch, dtype: torch.dtype, c_in: int, c_out: int, product_kernel: str
) -> None:
    """With product workers on, a submanifold convolution whose offsets take the joined
    pass computes its centre product as the first item of the offsets' split: the
    outputs equal the dense reference and, bit for bit, one worker's (centre product
    first, then the joined pass)."""
    from vinelpr.sparse import workers

    monkeypatch.setattr(workers, "MIN_SPLIT_WORK", 0)
    merged = []
    real = functional._centre_and_pairs_joined

    def counting(*args):
        merged.append(len(args[4]))
        return real(*args)

    monkeypatch.setattr(functional, "_centre_and_pairs_joined", counting)
    coords = random_coords(43, (700, 500), extent=12, origin=-6)
    kmap = build_kernel_map(coords, coords, 1, kernel_offsets(3), same=True)
    feats = feats_for(coords.shape[0], c_in, 0).to(dtype)
    weight = feats_for(27 * c_in, c_out, 1).view(27, c_in, c_out).to(dtype)

    def none_merged() -> None:
        assert merged == []

    serial, split = _one_worker_then_two(
        lambda: sparse_conv(feats, weight, kmap, False, "pairs", "pairs"), none_merged
    )
    assert merged == [26]  # every offset but the centre has pairs here
    assert torch.equal(serial, split)
    reference = dense_conv(coords, feats.double(), weight.double(), 3, 1, 1, coords)
    torch.testing.assert_close(split.double(), reference, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize(
    ("dtype", "c_in", "c_out"), [(torch.float64, 6, 5), (torch.float32, 64, 96)]
)
def test_a_transposed_slot_convolution_shares_its_offsets_products(
    monkeypatch, dtype: torch.dtype, c_in: int, c_out: int, product_kernel: str
) -> None:
    """With product workers on, a kernel == stride transposed convolution whose products
    take ``torch.mm`` multiplies its child offsets one by one, shared between the workers,
    instead of in one batched product: the outputs equal the dense reference and, bit for
    bit, one worker's (oneDNN multiplies every offset in one product: not split)."""
    from vinelpr.sparse import workers

    monkeypatch.setattr(workers, "MIN_SPLIT_WORK", 0)
    shared = []
    real_run_split = workers.run_split

    def counting(run, items, work):
        shared.append((len(items), workers.splits(len(items), work)))
        return real_run_split(run, items, work)

    monkeypatch.setattr("vinelpr.sparse.functional.run_split", counting)
    coords = random_coords(47, (700, 500), extent=12, origin=-6)
    pmap, coarse = build_parent_map(coords, 1, 2)
    feats = feats_for(coarse.shape[0], c_in, 0).to(dtype)
    weight = feats_for(8 * c_in, c_out, 1).view(8, c_in, c_out).to(dtype)

    def one_batched_product() -> None:
        assert shared == []

    serial, split = _one_worker_then_two(
        lambda: conv_slots(feats, weight, pmap, transposed=True), one_batched_product
    )
    by_offset = dtype == torch.float64 or product_kernel == "mm"
    assert shared == ([(8, True)] if by_offset else [])
    assert torch.equal(serial, split)
    reference = dense_conv_transpose(coarse, feats.double(), weight.double(), 2, 2, 1, coords)
    torch.testing.assert_close(split.double(), reference, rtol=1e-4, atol=1e-4)


def test_a_forked_child_starts_with_one_product_worker() -> None:
    import multiprocessing

    from vinelpr.sparse import workers

    workers.set_product_workers(2)
    try:
        context = multiprocessing.get_context("fork")
        with context.Pool(1) as pool:
            assert pool.apply(workers.product_workers) == 1
        assert workers.product_workers() == 2
    finally:
        workers.set_product_workers(1)


def _with_two_workers(monkeypatch):
    from vinelpr.sparse import workers

    monkeypatch.setattr(workers, "MIN_SPLIT_WORK", 0)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    workers.set_product_workers(2)
    return workers, before


def test_a_held_back_helper_leaves_every_item_to_the_caller(monkeypatch) -> None:
    """While the helper thread cannot run (a busy CPU), the caller runs every item itself
    and returns without waiting for it; each item runs exactly once."""
    import threading

    workers, before = _with_two_workers(monkeypatch)
    release = threading.Event()
    try:
        blocker = workers._State.pool.submit(release.wait, 30)  # holds the only helper
        ran: list[tuple[int, str]] = []
        workers.run_split(
            lambda items: ran.extend((i, threading.current_thread().name) for i in items),
            range(6),
            work=1,
        )
        assert sorted(i for i, _ in ran) == list(range(6))
        assert {name for _, name in ran} == {threading.current_thread().name}
        release.set()
        blocker.result(timeout=30)
    finally:
        release.set()
        workers.set_product_workers(1)
        torch.set_num_threads(before)


def test_items_are_shared_between_both_threads_and_errors_reach_the_caller(monkeypatch) -> None:
    import threading

    workers, before = _with_two_workers(monkeypatch)
    try:
        started = threading.Barrier(2, timeout=30)
        names: dict[int, str] = {}

        def run(items):  # the first two items meet: one on each thread
            for i in items:
                if i < 2:
                    started.wait()
                names[i] = threading.current_thread().name

        workers.run_split(run, range(8), work=1)
        assert sorted(names) == list(range(8))
        assert len(set(names.values())) == 2

        helper_failed = threading.Event()

        def failing(items):
            if threading.current_thread().name.startswith("vinelpr"):
                helper_failed.set()
                raise RuntimeError("helper item failed")
            assert helper_failed.wait(30)  # the caller's first item waits for the helper's

        with pytest.raises(RuntimeError, match="helper item failed"):
            workers.run_split(failing, range(4), work=1)
    finally:
        workers.set_product_workers(1)
        torch.set_num_threads(before)


# --------------------------------------------------------------------------- product dtype


def run_with_product_dtype(conv, coords, feats, dtype):
    """``conv``'s outputs on ``(coords, feats)`` without autograd in float32 and then with
    its products in ``dtype``; checks that the latter are float32 on the same coordinates
    and that a forward autograd records still gives the float32 outputs."""
    x = SparseTensor(coords, feats)
    with torch.no_grad():
        full = conv(x)
    conv.set_product_dtype(dtype)
    with torch.no_grad():
        reduced = conv(x)
    assert reduced.feats.dtype == torch.float32 and torch.equal(reduced.coords, full.coords)
    tracked = conv(SparseTensor(coords, feats.clone().requires_grad_(True)))
    torch.testing.assert_close(tracked.feats.detach(), full.feats)  # autograd: float32
    return full, reduced


def _rounded(t: torch.Tensor) -> torch.Tensor:
    """``t`` rounded to bfloat16, in float64 (the operands the bfloat16 products see)."""
    return t.to(torch.bfloat16).double()


@pytest.mark.parametrize(
    ("k", "t", "algorithm", "c_in", "c_out"),
    [
        (3, 1, "pairs", 12, 20),
        (3, 1, "im2col", 6, 20),
        (3, 1, "col2im", 20, 6),
        (3, 1, "auto", 20, 6),
        (1, 1, "auto", 12, 20),
        (2, 2, "slots", 12, 20),
        (2, 2, "pairs", 12, 20),
        (3, 2, "pairs", 12, 20),
    ],
)
def test_bfloat16_products_match_the_dense_reference_on_rounded_operands(
    k: int, t: int, algorithm: str, c_in: int, c_out: int
) -> None:
    """Without autograd, products in bfloat16 give float32 outputs equal to a float64 dense
    convolution of the bfloat16-rounded features and weight, to the rounding of products
    to bfloat16; with autograd the float32 weight itself is used."""
    coords = random_coords(40 + k + t, (900, 600), extent=12, origin=-6)
    gen = torch.Generator().manual_seed(k * 10 + t)
    feats = torch.randn(coords.shape[0], c_in, generator=gen)
    conv = Conv3d(c_in, c_out, k, stride=t, algorithm=algorithm)
    full, y = run_with_product_dtype(conv, coords, feats, torch.bfloat16)
    ref = dense_conv(coords, _rounded(feats), _rounded(conv.weight.detach()), k, t, 1, y.coords)
    scale = float(ref.abs().max())
    assert float((y.feats.double() - ref).abs().max()) <= 1e-2 * scale
    assert not torch.equal(y.feats, full.feats)  # the products did run in bfloat16


def test_bfloat16_transposed_products_match_the_dense_reference() -> None:
    fine = random_coords(51, (700, 500), extent=12, origin=-6)
    coarse = Conv3d(1, 1, 2, stride=2)(SparseTensor(fine, torch.ones(fine.shape[0], 1)))
    feats = torch.randn(len(coarse), 16, generator=torch.Generator().manual_seed(3))
    for algorithm in ("slots", "pairs"):
        up = ConvTranspose3d(16, 8, 2, stride=2, algorithm=algorithm)
        up.set_product_dtype(torch.bfloat16)
        with torch.inference_mode():
            y = up(coarse.replace(feats))
        ref = dense_conv_transpose(
            coarse.coords, _rounded(feats), _rounded(up.weight.detach()), 2, 2, 1, fine
        )
        assert y.feats.dtype == torch.float32
        assert float((y.feats.double() - ref).abs().max()) <= 1e-2 * float(ref.abs().max())


def test_the_product_copy_follows_the_weight_and_refuses_autograd() -> None:
    conv = Conv3d(4, 5, 3)
    conv.set_product_dtype(torch.bfloat16)
    with torch.no_grad():
        first = conv.product_weight()
        assert first.dtype == torch.bfloat16
        assert conv.product_weight() is first  # cached
        conv.weight.mul_(2.0)  # an in-place change (an optimiser step, a load)
        second = conv.product_weight()
    assert second is not first
    assert torch.equal(second, (conv.weight.detach()).to(torch.bfloat16))
    assert conv.product_weight() is conv.weight  # autograd on: the weight itself
    conv.set_product_dtype(None)
    with torch.no_grad():
        assert conv.product_weight() is conv.weight
    with pytest.raises(SparseTensorError, match="floating point"):
        conv.set_product_dtype(torch.int16)
    coords = _tiny()
    kmap = build_kernel_map(coords, coords, 1, kernel_offsets(3), same=True)
    feats = torch.randn(coords.shape[0], 4, requires_grad=True)
    with pytest.raises(ValueError, match="inference"):
        sparse_conv(feats, conv.weight.detach().to(torch.bfloat16), kmap)


def test_reduced_precision_products_run_on_padded_rows() -> None:
    """bfloat16 forward products see row counts rounded up to the bucket (fewer kernel
    shapes), and return exactly the rows asked for; float32 products are
    ``products.product`` (oneDNN or ``mm``) on the rows as they are."""
    from vinelpr.sparse.products import product

    gen = torch.Generator().manual_seed(0)
    a = torch.randn(37, 24, generator=gen)
    b = torch.randn(24, 10, generator=gen)
    assert torch.equal(functional.forward_mm(a, b), product(a, b))
    out = torch.empty(37, 10, dtype=torch.bfloat16)
    reduced = functional.forward_mm(a.bfloat16(), b.bfloat16(), out=out)
    assert reduced is out and reduced.shape == (37, 10)
    reference = _rounded(a) @ _rounded(b)
    assert float((reduced.double() - reference).abs().max()) <= 1e-2 * float(reference.abs().max())
    assert 37 % functional.PRODUCT_ROW_BUCKET  # the padded path was taken


def test_packed_weights_are_made_at_preparation_and_keep_the_network_bits(
    monkeypatch, onednn_products_on: str
) -> None:
    """pack_conv_weights packs the weights of the convolutions whose per-offset products
    read packed copies (here the second 3x3x3 one; not the first, of one input channel,
    not the 1x1x1, not the 2x2x2 / 2 one of parent slots), so that the inference forward
    reads them and makes none; its outputs have the bits of the plain weights' forward."""
    from torch.utils.weak import WeakIdKeyDictionary

    from vinelpr.sparse import pack_conv_weights, products, set_packed_weights

    if not products.packed_weights_on():
        pytest.skip("this torch cannot pack oneDNN weights")
    monkeypatch.setattr(products._Packing, "cache", WeakIdKeyDictionary())
    read = []
    real_packed_weights = products.packed_weights

    def reading(weights):
        found = real_packed_weights(weights)
        read.append((weights, found))
        return found

    monkeypatch.setattr(products, "packed_weights", reading)
    torch.manual_seed(3)
    net = torch.nn.Sequential(
        Conv3d(1, 48, 3), Conv3d(48, 64, 3), Conv3d(64, 64, 1), Conv3d(64, 96, 2, stride=2)
    ).eval()
    coords = random_coords(17, (3000, 2000), extent=18)
    x = SparseTensor(coords, feats_for(coords.shape[0], 1, 2).float())
    assert pack_conv_weights(net) == 1
    assert [id(w) for w in products._Packing.cache] == [id(net[1].weight)]
    made = products._Packing.cache[net[1].weight]
    read.clear()
    previous = set_packed_weights(False)
    try:
        with torch.inference_mode():
            plain = net(x).feats
    finally:
        set_packed_weights(previous)
    with torch.inference_mode():
        packed = net(x).feats
    # the plain forward read no copy, the packed one the copies made at preparation
    assert [found is None for _, found in read] == [True, False]
    assert read[1][0] is net[1].weight and read[1][1] is made[1]
    assert products._Packing.cache[net[1].weight] is made
    assert torch.equal(packed, plain)
