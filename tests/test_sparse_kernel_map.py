"""Kernel maps, parent maps and coordinate helpers against brute-force Python references."""

from __future__ import annotations

import itertools

import pytest
import torch

from vinelpr.sparse import SparseTensor, SparseTensorError
from vinelpr.sparse.kernel_map import (
    build_kernel_map,
    build_parent_map,
    count_duplicates,
    downsample_coords,
    kernel_offsets,
)


def random_coords(seed: int, counts: tuple[int, ...], extent: int, stride: int = 1) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    parts = []
    for b, n in enumerate(counts):
        xyz = torch.unique(torch.randint(-extent, extent, (n, 3), generator=gen), dim=0) * stride
        parts.append(torch.cat([torch.full((xyz.shape[0], 1), b), xyz], 1))
    coords = torch.cat(parts)
    return coords[torch.randperm(coords.shape[0], generator=gen)].int()


def brute_table(a: torch.Tensor, b: torch.Tensor, unit: int, offsets: torch.Tensor) -> torch.Tensor:
    """table[j, k] = row i of a with a[i] == b[j] + offsets[k] * unit, else len(a)."""
    where = {tuple(row): i for i, row in enumerate(a.tolist())}
    table = torch.full((b.shape[0], offsets.shape[0]), a.shape[0], dtype=torch.long)
    for j, (bb, x, y, z) in enumerate(b.tolist()):
        for k, (ox, oy, oz) in enumerate(offsets.tolist()):
            i = where.get((bb, x + ox * unit, y + oy * unit, z + oz * unit))
            if i is not None:
                table[j, k] = i
    return table


def test_kernel_offsets_order_and_centring() -> None:
    k3 = kernel_offsets(3)
    assert k3.shape == (27, 3)
    assert k3[0].tolist() == [-1, -1, -1] and k3[1].tolist() == [-1, -1, 0]
    assert k3[3].tolist() == [-1, 0, -1] and k3[9].tolist() == [0, -1, -1]
    assert k3[13].tolist() == [0, 0, 0]
    assert torch.equal(k3.flip(0), -k3)  # offset K-1-k mirrors offset k
    assert kernel_offsets(2).tolist() == [list(p) for p in itertools.product((0, 1), repeat=3)]
    assert kernel_offsets(1).tolist() == [[0, 0, 0]]
    assert kernel_offsets(5).min() == -2 and kernel_offsets(4).max() == 3
    with pytest.raises(SparseTensorError):
        kernel_offsets(0)


def test_joined_pairs_are_the_pairs_of_their_offsets_one_after_another() -> None:
    """Ascending offsets (runs of adjacent offsets, gaps across the identity, one, none)
    and offsets in any order give the concatenation of pairs(k)."""
    coords = random_coords(3, (70, 40), extent=3)
    kmap = build_kernel_map(coords, coords, 1, kernel_offsets(3), same=True)
    ident = kmap.identity_offset
    every = tuple(k for k in range(27) if k != ident)
    for offsets in (every, (0, 1, 2, 5, 6, 20), (4,), (), (26, 3, 9)):
        a, b, bounds = kmap.joined_pairs(offsets)
        parts = [p for p in map(kmap.pairs, offsets) if p is not None]
        expected_a, expected_b = [p[0] for p in parts], [p[1] for p in parts]
        empty = torch.empty(0, dtype=torch.long)
        assert torch.equal(a, torch.cat([empty, *expected_a]))
        assert torch.equal(b, torch.cat([empty, *expected_b]))
        assert bounds == [0, *itertools.accumulate(kmap.counts[k] for k in offsets)]


@pytest.mark.parametrize("k", [1, 3, 5])
@pytest.mark.parametrize("unit", [1, 4])
@pytest.mark.parametrize("dense_limit", [0, 1 << 24])
def test_submanifold_map_matches_brute_force(k: int, unit: int, dense_limit: int) -> None:
    coords = random_coords(k + unit, (90, 60, 40), extent=4, stride=unit)
    offsets = kernel_offsets(k)
    kmap = build_kernel_map(coords, coords, unit, offsets, same=True, dense_limit=dense_limit)
    expected = brute_table(coords, coords, unit, offsets)
    assert torch.equal(kmap.table("b").long(), expected)
    assert torch.equal(kmap.table("a").long(), brute_table(coords, coords, -unit, offsets))
    assert kmap.identity_offset == k**3 // 2
    assert kmap.num_pairs == int((expected != coords.shape[0]).sum())
    for j in range(k**3):
        p = kmap.pairs(j)
        if j == kmap.identity_offset:
            assert p is None
            continue
        hit = (expected[:, j] != coords.shape[0]).nonzero().squeeze(1)
        if hit.numel() == 0:
            assert p is None
            continue
        a, b = p
        assert torch.equal(b, hit) and torch.equal(a, expected[hit, j])
        assert kmap.counts[j] == hit.numel()


@pytest.mark.parametrize(("k", "factor"), [(3, 2), (2, 4), (1, 2), (2, 1)])
@pytest.mark.parametrize("dense_limit", [0, 1 << 24])
def test_map_between_two_sets_matches_brute_force(k: int, factor: int, dense_limit: int) -> None:
    fine = random_coords(3 * k + factor, (80, 50), extent=5, stride=2)
    coarse = (
        downsample_coords(fine, 2, factor)[0] if factor > 1 else random_coords(9, (70, 40), 5, 2)
    )
    offsets = kernel_offsets(k)
    kmap = build_kernel_map(fine, coarse, 2, offsets, dense_limit=dense_limit)
    expected = brute_table(fine, coarse, 2, offsets)
    assert torch.equal(kmap.table("b").long(), expected)
    # reverse table: for every fine row and offset, the coarse row it feeds (or len(coarse))
    reverse = torch.full((fine.shape[0], offsets.shape[0]), coarse.shape[0], dtype=torch.long)
    hit = (expected != fine.shape[0]).nonzero()
    reverse[expected[hit[:, 0], hit[:, 1]], hit[:, 1]] = hit[:, 0]
    assert torch.equal(kmap.table("a").long(), reverse)
    assert kmap.identity_offset is None


def test_map_without_any_pair_and_empty_sets() -> None:
    a = torch.tensor([[0, 0, 0, 0]], dtype=torch.int32)
    b = torch.tensor([[0, 50, 50, 50]], dtype=torch.int32)
    kmap = build_kernel_map(a, b, 1, kernel_offsets(3))
    assert kmap.num_pairs == 0 and all(kmap.pairs(k) is None for k in range(27))
    empty = build_kernel_map(a[:0], b, 1, kernel_offsets(3))
    assert empty.table("b").shape == (1, 27) and empty.num_pairs == 0


def test_downsample_uses_floor_for_negative_coordinates() -> None:
    fine = torch.tensor([[0, -1, 0, 1], [0, -2, 1, 0], [0, 1, -3, 3], [1, -1, 0, 1]]).int()
    coarse, parent = downsample_coords(fine, 1, 2)
    assert coarse.tolist() == [[0, -2, 0, 0], [0, 0, -4, 2], [1, -2, 0, 0]]
    assert parent.tolist() == [0, 0, 1, 2]
    scaled = torch.cat([fine[:, :1], fine[:, 1:] * 2], 1)
    coarse4, _ = downsample_coords(scaled, 2, 2)  # stride 2 -> 4
    assert coarse4.tolist() == [[0, -4, 0, 0], [0, 0, -8, 4], [1, -4, 0, 0]]


def test_parent_map_matches_brute_force() -> None:
    fine = random_coords(5, (120, 70), extent=6)
    pmap, coarse = build_parent_map(fine, 1, 2)
    rows = {tuple(r): i for i, r in enumerate(coarse.tolist())}
    for i, (b, x, y, z) in enumerate(fine.tolist()):
        parent = (b, 2 * (x // 2), 2 * (y // 2), 2 * (z // 2))
        assert pmap.coarse_idx[i] == rows[parent]
        assert pmap.kidx[i] == ((x % 2) * 2 + y % 2) * 2 + z % 2
    assert pmap.fine_idx is None
    assert pmap.slot.unique().numel() == fine.shape[0]
    table = pmap.kernel_map().table("b").long()
    assert torch.equal(table, brute_table(fine, coarse, 1, kernel_offsets(2)))


@pytest.mark.parametrize(("stride", "factor"), [(1, 2), (2, 4), (1, 6), (4, 2)])
def test_parent_map_child_offsets_of_negative_coordinates(stride: int, factor: int) -> None:
    """Each fine voxel's offset inside its parent cell is the floor modulo of its
    coordinates (a bitwise and for powers of two, remainder otherwise), negative ones
    included, and matches the parent's coordinates."""
    gen = torch.Generator().manual_seed(stride * 10 + factor)
    xyz = torch.randint(-40, 40, (300, 3), generator=gen) * stride
    fine = torch.unique(torch.cat([torch.zeros(300, 1, dtype=torch.long), xyz], 1), dim=0).int()
    pmap, coarse = build_parent_map(fine, stride, factor)
    cell = stride * factor
    for i, (_, x, y, z) in enumerate(fine.tolist()):
        u = [x // stride, y // stride, z // stride]
        assert pmap.kidx[i] == ((u[0] % factor) * factor + u[1] % factor) * factor + u[2] % factor
        parent = coarse[pmap.coarse_idx[i]].tolist()
        assert parent[1:] == [cell * (x // cell), cell * (y // cell), cell * (z // cell)]


def test_parent_map_onto_a_given_coarse_set_skips_missing_parents() -> None:
    fine = random_coords(6, (100,), extent=6)
    _, coarse = build_parent_map(fine, 1, 2)
    kept = coarse[::2]
    pmap, same = build_parent_map(fine, 1, 2, kept)
    assert same is kept
    rows = {tuple(r): i for i, r in enumerate(kept.tolist())}
    expected = {}
    for i, (b, x, y, z) in enumerate(fine.tolist()):
        j = rows.get((b, 2 * (x // 2), 2 * (y // 2), 2 * (z // 2)))
        if j is not None:
            expected[i] = j
    assert pmap.fine_idx is not None
    assert dict(zip(pmap.fine_idx.tolist(), pmap.coarse_idx.tolist(), strict=True)) == expected


def test_count_duplicates_and_key_range_errors() -> None:
    coords = torch.tensor([[0, 1, 2, 3], [0, 1, 2, 3], [1, 1, 2, 3], [0, 1, 2, 3]]).int()
    assert count_duplicates(coords) == 2
    assert count_duplicates(coords[2:3]) == 0
    far = torch.tensor([[0, -(2**30), -(2**30), -(2**30)], [0, 2**30, 2**30, 2**30]]).int()
    with pytest.raises(SparseTensorError, match="too large"):
        build_kernel_map(far, far, 1, kernel_offsets(3), same=True)


def test_manager_caches_coordinates_per_stride() -> None:
    coords = random_coords(7, (60, 30), extent=8)
    x = SparseTensor(coords, torch.ones(coords.shape[0], 1))
    m = x.manager
    first = m.kernel_map(1, 2, 2)
    assert m.kernel_map(1, 2, 2) is first
    k3 = m.kernel_map(1, 2, 3)  # a different kernel between the same strides
    assert k3 is not first and m.strides == [1, 2]
    assert k3.n_b == first.n_coarse
    m.kernel_map(1, 4, 4)
    assert torch.equal(m.coords(4), downsample_coords(coords, 1, 4)[0])
    with pytest.raises(SparseTensorError, match="no coordinates at tensor stride 8"):
        m.coords(8)
    with pytest.raises(SparseTensorError, match="not a multiple"):
        m.kernel_map(2, 3, 3)


def test_a_kernel_map_takes_either_its_table_or_a_lookup() -> None:
    from vinelpr.sparse.kernel_map import DenseLookup, KernelMap

    keys = torch.tensor([0, 2], dtype=torch.int32)
    lookup = DenseLookup(keys, keys, torch.tensor([0, 1], dtype=torch.int32), 4)
    with pytest.raises(SparseTensorError, match="table or a lookup"):
        KernelMap(2, 2, None)
    with pytest.raises(SparseTensorError, match="table or a lookup"):
        KernelMap(2, 2, lookup.table(), lookup=lookup)
    lazy = KernelMap(2, 2, None, lookup=lookup)
    assert lazy.kernel_volume == 2 and lazy.lookup is lookup
    # cell 0 + 1 and cell 2 + 1 are empty: only the zero offset pairs each voxel with itself
    assert lazy.table("b").tolist() == [[0, 2], [1, 2]] and lazy.lookup is None
    assert lazy.counts == [2, 0]
