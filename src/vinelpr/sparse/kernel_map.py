"""Kernel maps: which input voxel feeds which output voxel through which kernel weight.

Two coordinate sets take part in every map: a *fine* set ``A`` at tensor stride ``unit``
and a set ``B`` (the same set, or a coarser one). A pair ``(a, b)`` belongs to kernel
offset ``k`` when ``coord_A[a] == coord_B[b] + offsets[k] * unit``. A convolution reads
``A`` and writes ``B``; a transposed convolution uses the same map with the roles
swapped, so the encoder's maps serve the decoder too.

Coordinates are linearised into integer keys over the bounding box of both sets (int32
when the box allows). Neighbours are found in one vectorised lookup, either in a dense
volume (when the box is small) or by ``torch.sort`` + ``torch.searchsorted``; a
submanifold map (``A is B``, odd kernel) searches only half the offsets, since offset
``k`` and its mirror ``K - 1 - k`` hold the same pairs, swapped. A dense lookup is kept
(:class:`DenseLookup`) until the map's table is first needed: a forward that gathers
every offset (the input layer) reads its neighbours' features straight from a volume and
never builds it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
from torch import Tensor

from vinelpr.sparse.errors import SparseTensorError

#: Largest dense lookup volume (int32 cells, 64 MiB).
DENSE_LIMIT = 1 << 24
#: The dense volume is used only when it is at most this many times the number of lookups.
DENSE_RATIO = 16
_INT32_LIMIT = 1 << 31
#: Lookups per chunk when searching neighbours (bounds the temporary memory).
_CHUNK = 1 << 22


def kernel_offsets(kernel_size: int, device: torch.device | str | None = None) -> Tensor:
    """Offsets (K, 3) int64 of a cubic kernel, x varying slowest.

    Odd kernels are centred (``-(k//2) .. k//2``); even kernels start at 0 (``0 .. k-1``),
    as in MinkowskiEngine. For odd kernels offset ``K - 1 - k`` is ``-offsets[k]``.
    """
    if kernel_size < 1:
        raise SparseTensorError(f"kernel_size must be >= 1, got {kernel_size}")
    start = -(kernel_size // 2) if kernel_size % 2 else 0
    r = torch.arange(start, start + kernel_size, dtype=torch.long, device=device)
    return torch.cartesian_prod(r, r, r).reshape(-1, 3)


@dataclass(frozen=True)
class _Packer:
    """Linearises (batch, x, y, z) integer rows inside a bounding box into integer keys."""

    lo: Tensor  # (3,) lowest x, y, z
    ext: tuple[int, int, int]
    num_batches: int

    @classmethod
    def covering(cls, xyz_lo: Tensor, xyz_hi: Tensor, num_batches: int) -> _Packer:
        ext_t = (xyz_hi - xyz_lo + 1).tolist()
        ext = (int(ext_t[0]), int(ext_t[1]), int(ext_t[2]))
        volume = num_batches * ext[0] * ext[1] * ext[2]
        if volume >= 1 << 62:
            raise SparseTensorError(
                f"coordinate range too large for 64-bit keys: {num_batches} batch items x {ext}"
            )
        return cls(xyz_lo, ext, num_batches)

    @property
    def volume(self) -> int:
        return self.num_batches * self.ext[0] * self.ext[1] * self.ext[2]

    @property
    def steps(self) -> tuple[int, int, int]:
        """Key increments of a unit step in x, y and z."""
        return (self.ext[1] * self.ext[2], self.ext[2], 1)

    def keys(self, batch: Tensor, xyz: Tensor) -> Tensor:
        r = xyz - self.lo
        return ((batch * self.ext[0] + r[:, 0]) * self.ext[1] + r[:, 1]) * self.ext[2] + r[:, 2]

    def deltas(self, offsets: Tensor) -> Tensor:
        sx, sy, sz = self.steps
        return offsets[:, 0] * sx + offsets[:, 1] * sy + offsets[:, 2] * sz

    def unpack(self, keys: Tensor) -> tuple[Tensor, Tensor]:
        z = keys % self.ext[2]
        rest = keys // self.ext[2]
        y = rest % self.ext[1]
        rest = rest // self.ext[1]
        x = rest % self.ext[0]
        batch = rest // self.ext[0]
        return batch, torch.stack([x, y, z], 1) + self.lo


def _split(coords: Tensor, unit: int) -> tuple[Tensor, Tensor]:
    """Batch column and x, y, z in units of ``unit`` (int64; floor division, an arithmetic
    shift for powers of two)."""
    c = coords.long()
    xyz = c[:, 1:]
    if unit == 1:
        return c[:, 0], xyz
    if unit & (unit - 1) == 0:
        return c[:, 0], xyz >> (unit.bit_length() - 1)
    return c[:, 0], torch.div(xyz, unit, rounding_mode="floor")


def _box(xyz: Tensor) -> tuple[Tensor, Tensor]:
    """Lowest and highest x, y, z (3,) of non-empty rows."""
    lo, hi = torch.aminmax(xyz, dim=0)
    return lo, hi


@dataclass(frozen=True)
class DenseLookup:
    """A kernel map's neighbour lookup in a dense volume, kept until the table is needed.

    ``a_keys`` / ``b_keys`` are the voxels' cells in a volume of ``volume`` cells that
    holds every ``b + offset``; ``deltas`` the cell step of each offset. A convolution
    that gathers every offset's neighbours can read them straight from a volume of
    features (:meth:`feature_volume`, :meth:`queries`) and skip the table.
    """

    a_keys: Tensor
    b_keys: Tensor
    deltas: Tensor
    volume: int

    def table(self) -> Tensor:
        """The (n_b, K) neighbour table (see :class:`KernelMap`)."""
        return _neighbour_table(self.a_keys, self.b_keys, self.deltas, self.volume, dense=True)

    def feature_volume(self, x: Tensor) -> Tensor:
        """(volume, C) features: row ``a_keys[a]`` holds ``x[a]``, every other row zeros."""
        grid = x.new_zeros((self.volume, x.shape[1]))
        return grid.index_copy_(0, self.a_keys.long(), x)

    def queries(self, start: int, stop: int) -> Tensor:
        """Cells of the neighbours of ``b`` in ``start:stop``, offset-minor (flat)."""
        return (self.b_keys[start:stop].unsqueeze(1) + self.deltas.unsqueeze(0)).view(-1)


def _joined_runs(flat: Tensor, runs: list[list[int]]) -> Tensor:
    """The positions ``start:stop`` of every run of ``flat`` one after another (a view for
    one run)."""
    if len(runs) == 1:
        return flat[runs[0][0] : runs[0][1]]
    return torch.cat([flat[:0], *(flat[s:e] for s, e in runs)])


class KernelMap:
    """Neighbours per kernel offset: ``coord_A[a] = coord_B[b] + offsets[k] * unit``.

    The map is held as a neighbour table ``table("b")`` (n_b, K): for every ``b`` and
    offset ``k`` the paired ``a`` (or ``n_a`` where there is none). Per-offset index pairs
    ``pairs(k) = (a_idx, b_idx)`` and the reverse table ``table("a")`` are derived on
    first use and cached. Within one offset every ``a`` and every ``b`` occurs at most
    once, so per-offset scatters never collide (deterministic on every device).
    ``identity_offset`` names the offset whose pairs are ``a == b`` for every voxel (the
    centre of a submanifold map); ``symmetric`` maps (A is B, odd kernel) have
    ``table("a") == table("b")`` with the offsets reversed.
    """

    def __init__(
        self,
        n_a: int,
        n_b: int,
        table_b: Tensor | None,
        identity_offset: int | None = None,
        symmetric: bool = False,
        *,
        lookup: DenseLookup | None = None,
    ) -> None:
        if (table_b is None) == (lookup is None):
            raise SparseTensorError("a kernel map takes its neighbour table or a lookup")
        if table_b is not None:
            if table_b.dim() != 2 or table_b.shape[0] != n_b:
                raise SparseTensorError(
                    f"neighbour table must be ({n_b}, K), got {tuple(table_b.shape)}"
                )
            self.kernel_volume = int(table_b.shape[1])
            self._device = table_b.device
        else:
            assert lookup is not None
            self.kernel_volume = int(lookup.deltas.numel())
            self._device = lookup.b_keys.device
        self.n_a = n_a
        self.n_b = n_b
        self.identity_offset = identity_offset
        self.symmetric = symmetric
        #: The dense lookup that builds ``table("b")`` on first use (None once built).
        self.lookup = lookup
        self._tables: dict[str, Tensor] = {} if table_b is None else {"b": table_b}
        self._pairs: dict[int, tuple[Tensor, Tensor]] = {}
        self._blocks: dict[tuple[str, int], list[list[int]] | None] = {}
        self._columns: dict[tuple[str, tuple[int, ...]], Tensor] = {}
        self._counts: list[int] | None = None
        self._num_pairs: int | None = None
        self._flat: tuple[Tensor, Tensor, Tensor] | None = None
        self._joined: dict[tuple[int, ...], tuple[Tensor, Tensor, list[int]]] = {}

    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def num_pairs(self) -> int:
        """Total number of (input, output) pairs, the identity offset included."""
        if self._num_pairs is None:
            self._num_pairs = int(torch.count_nonzero(self.table("b") != self.n_a))
        return self._num_pairs

    @property
    def counts(self) -> list[int]:
        """Number of pairs of every offset."""
        if self._counts is None:
            table = self.table("b")
            if self.n_b == 0:
                self._counts = [0] * self.kernel_volume
            else:
                self._counts = torch.count_nonzero(table != self.n_a, dim=0).tolist()
        return self._counts

    @property
    def has_pairs(self) -> bool:
        """Whether the per-offset index pairs have been derived (see :meth:`pairs`)."""
        return self._flat is not None

    def prepare_pairs(self) -> None:
        """Derive the per-offset index pairs now rather than on first use."""
        if self._flat is None:
            self._derive_pairs()

    def pairs(self, k: int) -> tuple[Tensor, Tensor] | None:
        """Index tensors ``(a_idx, b_idx)`` of offset ``k`` (b ascending); None when empty.

        The identity offset returns None as well: callers treat it as a dense product.
        """
        if k == self.identity_offset:
            return None
        if not self._pairs:
            self._derive_pairs()
        pair = self._pairs[k]
        return pair if pair[1].numel() else None

    def _derive_pairs(self) -> None:
        """Split the table into per-offset index pairs (one pass over all offsets)."""
        table = self.table("b")
        kv = self.kernel_volume
        hit = (table != self.n_a).t().nonzero()  # (P, 2) = (offset, b), offset-major
        k_idx, b_idx = hit[:, 0], hit[:, 1]
        a_idx = table.reshape(-1).index_select(0, b_idx * kv + k_idx).long()
        counts = torch.bincount(k_idx, minlength=kv).tolist()
        self._counts = counts
        self._flat = (k_idx, a_idx, b_idx)
        for k, (a, b) in enumerate(
            zip(torch.split(a_idx, counts), torch.split(b_idx, counts), strict=True)
        ):
            self._pairs[k] = (a, b)

    def joined_pairs(self, offsets: tuple[int, ...]) -> tuple[Tensor, Tensor, list[int]]:
        """The pairs of ``offsets`` one after another: ``(a_idx, b_idx, bounds)`` (cached).

        Offset ``offsets[j]`` holds positions ``bounds[j]:bounds[j + 1]``, in the order of
        :meth:`pairs`.
        """
        if offsets not in self._joined:
            if not self._pairs:
                self._derive_pairs()
            assert self._flat is not None
            counts = self.counts
            bounds = [0, *itertools.accumulate(counts[k] for k in offsets)]
            if all(x < y for x, y in itertools.pairwise(offsets)):
                # the flat pairs are offset-major: runs of adjacent offsets are slices
                _, a_idx, b_idx = self._flat
                starts = [0, *itertools.accumulate(counts)]
                runs: list[list[int]] = []
                for k in offsets:
                    if runs and runs[-1][1] == starts[k]:
                        runs[-1][1] = starts[k + 1]
                    else:
                        runs.append([starts[k], starts[k + 1]])
                a, b = _joined_runs(a_idx, runs), _joined_runs(b_idx, runs)
            else:
                none = torch.empty(0, dtype=torch.long, device=self.device)
                pairs = [self._pairs[k] for k in offsets]
                a = torch.cat([none, *(a for a, _ in pairs)])
                b = torch.cat([none, *(b for _, b in pairs)])
            self._joined[offsets] = (a, b, bounds)
        return self._joined[offsets]

    def blocks(self, side: str, rows: int) -> list[list[int]] | None:
        """Per offset, where its pairs cross every multiple of ``rows`` on ``side``.

        ``blocks(side, rows)[k][j]`` is the position, within the pairs of offset k, of the
        first pair whose ``side`` index is ``>= j * rows``; so the pairs of one block of
        rows are a contiguous slice. None when the ``side`` indices of some offset are not
        ascending (unsorted coordinates).
        """
        key = (side, rows)
        if key not in self._blocks:
            if self._flat is None:
                self._derive_pairs()
            assert self._flat is not None
            k_idx, a_idx, b_idx = self._flat
            n = self.n_b if side == "b" else self.n_a
            idx = b_idx if side == "b" else a_idx
            # pairs are offset-major, so (offset, index) keys ascend when each offset's do
            keys = k_idx * (n + 1) + idx
            if keys.numel() > 1 and bool((keys[1:] < keys[:-1]).any()):
                self._blocks[key] = None
            else:
                device = keys.device
                bounds = torch.arange(0, n + rows, rows, device=device).clamp_(max=n)
                ks = torch.arange(self.kernel_volume, device=device).unsqueeze(1)
                pos = torch.searchsorted(keys, (ks * (n + 1) + bounds).reshape(-1))
                pos = pos.view(self.kernel_volume, -1)
                starts = torch.tensor([0, *self.counts], device=device).cumsum(0)[:-1]
                self._blocks[key] = (pos - starts.unsqueeze(1)).tolist()
        return self._blocks[key]

    def table(self, side: str) -> Tensor:
        """Neighbour table for gathering.

        ``table("b")`` is (n_b, K): the ``a`` paired with each ``b`` at offset k, or ``n_a``.
        ``table("a")`` is (n_a, K): the ``b`` paired with each ``a`` at offset k, or ``n_b``.
        """
        if side not in ("a", "b"):
            raise SparseTensorError(f"table side must be 'a' or 'b', got {side!r}")
        if side not in self._tables:
            if side == "b":
                assert self.lookup is not None
                self._tables["b"] = self.lookup.table()
                self.lookup = None
            else:
                self._tables["a"] = self._reverse_table()
        return self._tables[side]

    def columns(self, side: str, offsets: tuple[int, ...]) -> Tensor:
        """``table(side)`` restricted to some offsets, contiguous (cached)."""
        key = (side, offsets)
        if key not in self._columns:
            table = self.table(side)
            if offsets == tuple(range(self.kernel_volume)):
                self._columns[key] = table
            else:
                index = torch.tensor(offsets, device=table.device)
                self._columns[key] = table.index_select(1, index)
        return self._columns[key]

    def _reverse_table(self) -> Tensor:
        table_b = self.table("b")
        if self.symmetric:
            return table_b.flip(1).contiguous()
        kv = self.kernel_volume
        flat_b = table_b.reshape(-1)
        hit = (flat_b != self.n_a).nonzero().squeeze(1)
        a = flat_b.index_select(0, hit).long()
        b, k = hit // kv, hit % kv
        table_a = torch.full((self.n_a * kv,), self.n_b, dtype=table_b.dtype, device=table_b.device)
        table_a.scatter_(0, a * kv + k, b.to(table_b.dtype))
        return table_a.view(self.n_a, kv)


def _index_dtype(n: int, kv: int) -> torch.dtype:
    return torch.int32 if (n + 1) * kv < _INT32_LIMIT else torch.long


def _neighbour_table(
    a_keys: Tensor, b_keys: Tensor, deltas: Tensor, volume: int, dense: bool
) -> Tensor:
    """(n_b, D) table: the row of ``a_keys`` equal to ``b_key + delta``, or n_a; looked up
    in a dense volume of ``volume`` cells or, without ``dense``, by sort + searchsorted."""
    n_a, n_b, n_d = a_keys.numel(), b_keys.numel(), deltas.numel()
    device = a_keys.device
    dtype = _index_dtype(max(n_a, n_b), n_d)
    if dense:
        grid = torch.full((volume,), n_a, dtype=dtype, device=device)
        grid.index_copy_(0, a_keys.long(), torch.arange(n_a, dtype=dtype, device=device))
    else:
        sorted_keys, perm = torch.sort(a_keys)
        perm = torch.cat([perm.to(dtype), perm.new_full((1,), n_a).to(dtype)])
    table = torch.empty((n_b, n_d), dtype=dtype, device=device)
    rows = max(1, _CHUNK // max(n_d, 1))
    for s in range(0, n_b, rows):
        e = min(n_b, s + rows)
        query = (b_keys[s:e].unsqueeze(1) + deltas.unsqueeze(0)).view(-1)
        out = table[s:e].view(-1)
        if dense:
            torch.index_select(grid, 0, query, out=out)
        else:
            pos = torch.searchsorted(sorted_keys, query).clamp_(max=n_a - 1)
            miss = sorted_keys.index_select(0, pos) != query
            torch.index_select(perm, 0, pos.masked_fill_(miss, n_a), out=out)
    return table


def _mirror_fill(half: Tensor, n: int, kv: int) -> Tensor:
    """Full submanifold table from the first half of the offsets (offset K-1-k mirrors k)."""
    centre = kv // 2
    table = torch.empty((n, kv), dtype=half.dtype, device=half.device)
    table[:, :centre] = half
    table[:, centre] = torch.arange(n, dtype=half.dtype, device=half.device)
    table[:, centre + 1 :] = n
    flat_half = half.reshape(-1)
    hit = (flat_half != n).nonzero().squeeze(1)
    a = flat_half.index_select(0, hit).long()
    b, k = hit // centre, hit % centre
    table.view(-1).scatter_(0, a * kv + (kv - 1 - k), b.to(half.dtype))
    return table


def build_kernel_map(
    a_coords: Tensor,
    b_coords: Tensor,
    unit: int,
    offsets: Tensor,
    *,
    same: bool = False,
    dense_limit: int = DENSE_LIMIT,
) -> KernelMap:
    """Kernel map between fine coordinates ``a_coords`` (stride ``unit``) and ``b_coords``.

    ``offsets`` (K, 3) are in units of ``unit``. With ``same=True`` the two sets are one
    (``b_coords`` is ignored) and the kernel must be odd and centred: the centre is the
    identity and, when the lookup is a search, only half the offsets are searched (offset
    ``K - 1 - k`` holds the pairs of ``k`` swapped). Neighbours are looked up in a dense
    volume when the bounding box holds at most ``dense_limit`` cells (0 forces
    sort + searchsorted).
    """
    offsets = offsets.to(device=a_coords.device, dtype=torch.long)
    kv = offsets.shape[0]
    if same:
        if kv % 2 == 0 or not torch.equal(offsets, -offsets.flip(0)):
            raise SparseTensorError("a submanifold map needs an odd, centred kernel")
        b_coords = a_coords
    n_a, n_b = a_coords.shape[0], b_coords.shape[0]
    centre = kv // 2 if same else None
    if n_a == 0 or n_b == 0:
        table = torch.full((n_b, kv), n_a, dtype=torch.int32, device=a_coords.device)
        return KernelMap(n_a, n_b, table, centre, same)
    a_batch, a_xyz = _split(a_coords, unit)
    b_batch, b_xyz = (a_batch, a_xyz) if same else _split(b_coords, unit)
    off_lo, off_hi = _box(offsets)
    a_lo, a_hi = _box(a_xyz)
    b_lo, b_hi = (a_lo, a_hi) if same else _box(b_xyz)
    lo = torch.minimum(a_lo, b_lo + off_lo)
    hi = torch.maximum(a_hi, b_hi + off_hi)
    batch_max = a_batch.max() if same else torch.maximum(a_batch.max(), b_batch.max())
    num_batches = int(batch_max) + 1
    packer = _Packer.covering(lo, hi, num_batches)
    key_dtype = torch.int32 if packer.volume < _INT32_LIMIT else torch.long
    a_keys = packer.keys(a_batch, a_xyz).to(key_dtype)
    b_keys = a_keys if same else packer.keys(b_batch, b_xyz).to(key_dtype)
    deltas = packer.deltas(offsets).to(key_dtype)
    dense = packer.volume <= dense_limit and packer.volume <= DENSE_RATIO * (n_a + n_b * kv)
    if dense:
        lookup = DenseLookup(a_keys, b_keys, deltas, packer.volume)
        return KernelMap(n_a, n_b, None, centre, same, lookup=lookup)
    if same and kv > 1:
        half = _neighbour_table(a_keys, a_keys, deltas[:centre], packer.volume, dense=False)
        table = _mirror_fill(half, n_a, kv)
    else:
        table = _neighbour_table(a_keys, b_keys, deltas, packer.volume, dense=False)
    return KernelMap(n_a, n_b, table, centre, same)


def _dense_enough(volume: int, n: int) -> bool:
    """Whether a lookup volume of ``volume`` cells is cheap next to ``n`` keys."""
    return volume <= DENSE_LIMIT and volume <= DENSE_RATIO * max(n, 1)


def _unique_keys(keys: Tensor, volume: int) -> tuple[Tensor, Tensor]:
    """``torch.unique(keys, sorted=True, return_inverse=True)`` for keys in
    ``[0, volume)``: through an occupancy volume when it is small, which needs no sort."""
    if not _dense_enough(volume, keys.numel()):
        return torch.unique(keys, sorted=True, return_inverse=True)
    occupied = torch.zeros(volume, dtype=torch.bool, device=keys.device)
    occupied.index_fill_(0, keys, True)
    unique = occupied.nonzero().squeeze(1)
    rank = torch.empty(volume, dtype=torch.long, device=keys.device)
    rank.index_copy_(0, unique, torch.arange(unique.numel(), device=keys.device))
    return unique, rank.index_select(0, keys)


def count_duplicates(coords: Tensor) -> int:
    """Number of rows of (N, 4) integer coordinates that repeat an earlier row."""
    if coords.shape[0] < 2:
        return 0
    batch, xyz = _split(coords, 1)
    packer = _Packer.covering(*_box(xyz), int(batch.max()) + 1)
    keys = packer.keys(batch, xyz)
    if _dense_enough(packer.volume, keys.numel()):
        cells = torch.zeros(packer.volume, dtype=torch.int32, device=keys.device)
        cells.index_add_(0, keys, torch.ones_like(keys, dtype=torch.int32))
        return keys.numel() - int(torch.count_nonzero(cells))
    keys = torch.sort(keys).values
    return int(torch.count_nonzero(keys[1:] == keys[:-1]))


def downsample_coords(coords: Tensor, stride: int, factor: int) -> tuple[Tensor, Tensor]:
    """Coarse coordinates ``floor(c / (stride * factor)) * stride * factor``, unique and sorted.

    Returns ``(coarse int32 (M, 4), parent int64 (N,))`` where ``parent[i]`` is the row of
    ``coarse`` that fine voxel ``i`` falls into. Rows are sorted by (batch, x, y, z).
    """
    coarse_stride = stride * factor
    batch, xyz = _split(coords, coarse_stride)
    if coords.shape[0] == 0:
        return coords.new_zeros((0, 4), dtype=torch.int32), torch.zeros(
            0, dtype=torch.long, device=coords.device
        )
    packer = _Packer.covering(*_box(xyz), int(batch.max()) + 1)
    keys, parent = _unique_keys(packer.keys(batch, xyz), packer.volume)
    cb, cxyz = packer.unpack(keys)
    coarse = torch.cat([cb.unsqueeze(1), cxyz * coarse_stride], 1).to(torch.int32)
    return coarse, parent


class ParentMap:
    """Map of a convolution whose kernel equals its (even) stride: one parent per fine voxel.

    Fine voxel ``fine_idx[i]`` lies in coarse voxel ``coarse_idx[i]`` at kernel offset
    ``kidx[i]`` (offsets ``0 .. t-1`` per axis, x slowest); ``fine_idx`` is None when every
    fine voxel has a parent, in order. ``slot = coarse_idx * K + kidx`` is unique.
    """

    def __init__(
        self,
        n_fine: int,
        n_coarse: int,
        factor: int,
        fine_idx: Tensor | None,
        coarse_idx: Tensor,
        kidx: Tensor,
    ) -> None:
        self.n_fine = n_fine
        self.n_coarse = n_coarse
        self.factor = factor
        self.kernel_volume = factor**3
        self.fine_idx = fine_idx
        self.coarse_idx = coarse_idx
        self.kidx = kidx
        self.slot = coarse_idx * self.kernel_volume + kidx
        self._kernel_map: KernelMap | None = None

    @property
    def occupancy(self) -> float:
        """Mean fraction of the K child cells that are active per coarse voxel."""
        return self.coarse_idx.numel() / max(1, self.n_coarse * self.kernel_volume)

    @property
    def has_pairs(self) -> bool:
        """Whether the pairs of :meth:`kernel_map` have been derived."""
        return self._kernel_map is not None and self._kernel_map.has_pairs

    def prepare_pairs(self) -> None:
        """Build :meth:`kernel_map` and derive its per-offset pairs now."""
        self.kernel_map().prepare_pairs()

    def kernel_map(self) -> KernelMap:
        """The same pairs as a :class:`KernelMap` (A = fine, B = coarse)."""
        if self._kernel_map is None:
            kv = self.kernel_volume
            device = self.coarse_idx.device
            dtype = _index_dtype(max(self.n_fine, self.n_coarse), kv)
            table = torch.full((self.n_coarse * kv,), self.n_fine, dtype=dtype, device=device)
            if self.fine_idx is None:
                fine = torch.arange(self.n_fine, dtype=dtype, device=device)
            else:
                fine = self.fine_idx.to(dtype)
            table.scatter_(0, self.slot, fine)
            self._kernel_map = KernelMap(self.n_fine, self.n_coarse, table.view(self.n_coarse, kv))
        return self._kernel_map


def as_kernel_map(kmap: KernelMap | ParentMap) -> KernelMap:
    """The map as per-offset pairs: itself, or a parent map's :meth:`ParentMap.kernel_map`."""
    return kmap.kernel_map() if isinstance(kmap, ParentMap) else kmap


def _child_index(coords: Tensor, stride: int, factor: int) -> Tensor:
    """Kernel offset index (x slowest) of each fine voxel inside its parent cell."""
    _, u = _split(coords, stride)
    if factor & (factor - 1) == 0:  # floor modulo a power of two: the low bits, 20x faster
        r = u & (factor - 1)
    else:
        r = torch.remainder(u, factor)
    return (r[:, 0] * factor + r[:, 1]) * factor + r[:, 2]


def build_parent_map(
    fine_coords: Tensor, stride: int, factor: int, coarse_coords: Tensor | None = None
) -> tuple[ParentMap, Tensor]:
    """Parent map from fine coordinates (tensor stride ``stride``) to stride ``stride*factor``.

    Without ``coarse_coords`` the coarse set is generated (:func:`downsample_coords`);
    otherwise each fine voxel's parent is looked up in it (fine voxels whose parent is
    absent get no pair). Returns ``(map, coarse_coords)``.
    """
    if factor < 2 or factor % 2:
        raise SparseTensorError(f"a parent map needs an even factor >= 2, got {factor}")
    n_fine = fine_coords.shape[0]
    kidx = _child_index(fine_coords, stride, factor)
    if coarse_coords is None:
        coarse_coords, parent = downsample_coords(fine_coords, stride, factor)
        pmap = ParentMap(n_fine, coarse_coords.shape[0], factor, None, parent, kidx)
        return pmap, coarse_coords
    n_coarse = coarse_coords.shape[0]
    if n_fine == 0 or n_coarse == 0:
        empty = torch.zeros(0, dtype=torch.long, device=fine_coords.device)
        return ParentMap(n_fine, n_coarse, factor, empty, empty, empty), coarse_coords
    coarse_stride = stride * factor
    fb, fxyz = _split(fine_coords, coarse_stride)
    cb, cxyz = _split(coarse_coords, coarse_stride)
    (f_lo, f_hi), (c_lo, c_hi) = _box(fxyz), _box(cxyz)
    lo, hi = torch.minimum(f_lo, c_lo), torch.maximum(f_hi, c_hi)
    packer = _Packer.covering(lo, hi, int(torch.maximum(fb.max(), cb.max())) + 1)
    ckeys, perm = torch.sort(packer.keys(cb, cxyz))
    fkeys = packer.keys(fb, fxyz)
    pos = torch.searchsorted(ckeys, fkeys).clamp_(max=n_coarse - 1)
    found = ckeys[pos] == fkeys
    if bool(found.all()):
        fine_idx = None
        coarse_idx = perm[pos]
    else:
        fine_idx = found.nonzero().squeeze(1)
        coarse_idx = perm[pos[fine_idx]]
        kidx = kidx[fine_idx]
    return ParentMap(n_fine, n_coarse, factor, fine_idx, coarse_idx, kidx), coarse_coords
