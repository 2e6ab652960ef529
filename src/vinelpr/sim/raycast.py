"""Ray casting against triangle meshes: Embree (fast) and a brute-force numpy oracle.

Both casters take a list of meshes (one geometry each) and answer, for each ray,
the distance to the nearest hit within ``t_max``, the hit face as a global index
(faces numbered mesh after mesh) and the unit geometric normal. Directions must be
unit vectors, so distances are metres. A miss has distance ``inf`` and face -1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vinelpr.errors import VinelprError
from vinelpr.sim.meshing import Mesh

__all__ = ["EmbreeCaster", "Hits", "NumpyCaster", "make_caster"]


@dataclass(frozen=True)
class Hits:
    """Result of a cast: distance (N,), global face index (N,), unit normal (N, 3)."""

    distance: np.ndarray
    face: np.ndarray
    normal: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return self.face >= 0


def _check_rays(
    origins: np.ndarray, directions: np.ndarray, dtype: type = np.float64
) -> tuple[np.ndarray, np.ndarray]:
    o = np.ascontiguousarray(origins, dtype=dtype)
    d = np.ascontiguousarray(directions, dtype=dtype)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise VinelprError(
            f"rays need origins and directions of shape (N, 3), got {o.shape}, {d.shape}"
        )
    return o, d


class EmbreeCaster:
    """Nearest-hit queries through Embree (``embreex``), one geometry per mesh."""

    def __init__(self, meshes: Sequence[Mesh]) -> None:
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError as exc:  # pragma: no cover - embreex is a dependency
            raise VinelprError("the simulator needs the 'embreex' package for ray casting") from exc
        self._scene = rtcore_scene.EmbreeScene()
        sizes = [m.n_faces for m in meshes]
        self.face_offset = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._geom_offset: list[int] = []
        for mesh, offset in zip(meshes, self.face_offset[:-1], strict=True):
            if mesh.n_faces == 0:
                continue
            TriangleMesh(
                self._scene,
                np.ascontiguousarray(mesh.vertices, dtype=np.float32),
                np.ascontiguousarray(mesh.faces, dtype=np.int32),
            )
            self._geom_offset.append(int(offset))
        self._geom_offset_arr = np.asarray([*self._geom_offset, 0], dtype=np.int64)
        self.n_faces = int(self.face_offset[-1])

    def prepare(self) -> None:
        """Build the acceleration structure now (Embree builds it on the first query)."""
        self.intersect(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), 1e-6)

    def _run(
        self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cast float32 rays: (origins, directions, distance, face, raw normal); misses -1/inf."""
        o, d = _check_rays(origins, directions, np.float32)
        n = o.shape[0]
        # Embree writes each ray's hit distance into this array: it must be our own copy
        limit = np.empty(n, dtype=np.float32)
        limit[:] = np.minimum(t_max, 1e30)
        if n == 0 or not self._geom_offset:
            return o, d, np.full(n, np.inf, np.float32), np.full(n, -1, np.int64), np.zeros((n, 3))
        active = limit > 0
        everyone = bool(active.all())
        out = self._scene.run(
            o if everyone else o[active],
            d if everyone else d[active],
            dists=limit if everyone else limit[active],
            output=1,
        )
        geom = out["geomID"].astype(np.int64)
        miss = geom < 0
        # geomID -1 (a miss) picks the trailing 0 of the offsets; overwritten just below
        face_a = self._geom_offset_arr[geom] + out["primID"]
        face_a[miss] = -1
        dist_a = out["tfar"]
        dist_a[miss] = np.inf
        ng_a = out["Ng"]
        ng_a[miss] = 0.0  # the normal of a miss is undefined
        if everyone:
            return o, d, dist_a, face_a, ng_a
        distance = np.full(n, np.inf, np.float32)
        face = np.full(n, -1, dtype=np.int64)
        ng = np.zeros((n, 3), np.float32)
        distance[active], face[active], ng[active] = dist_a, face_a, ng_a
        return o, d, distance, face, ng

    def intersect(
        self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray | float = np.inf
    ) -> Hits:
        """Nearest hit of each ray with distance in (0, t_max].

        Rays are cast in float32 (Embree's precision); float32 contiguous input is
        used without a copy.
        """
        _, _, distance, face, ng = self._run(origins, directions, t_max)
        ng = ng.astype(np.float64)
        length = np.sqrt(np.einsum("ij,ij->i", ng, ng))
        return Hits(distance.astype(np.float64), face, ng / np.maximum(length, 1e-30)[:, None])

    def cast(
        self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray | float = np.inf
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lean nearest hits: distance (float32, inf on a miss), face (-1), |cos incidence|.

        The cosine between each ray and the hit surface's normal (0 on a miss) is all
        a LiDAR model needs of the normal.
        """
        _, d, distance, face, ng = self._run(origins, directions, t_max)
        dot = np.abs(np.einsum("ij,ij->i", ng, d))
        norm = np.sqrt(np.einsum("ij,ij->i", ng, ng))
        return distance, face, dot / np.maximum(norm, 1e-30)


class NumpyCaster:
    """Brute-force Moller-Trumbore over every ray-triangle pair; a test oracle only."""

    def __init__(self, meshes: Sequence[Mesh], chunk: int = 4_000_000) -> None:
        tris = [m.triangles() for m in meshes if m.n_faces]
        self._tri = np.concatenate(tris) if tris else np.zeros((0, 3, 3))
        self.n_faces = int(self._tri.shape[0])
        self._chunk = chunk

    def prepare(self) -> None:
        """Nothing to build for the brute-force caster."""

    def cast(
        self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray | float = np.inf
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lean nearest hits as :meth:`EmbreeCaster.cast` gives them."""
        hits = self.intersect(origins, directions, t_max)
        cos = np.abs(np.einsum("ij,ij->i", hits.normal, np.asarray(directions, np.float64)))
        return hits.distance.astype(np.float32), hits.face, cos

    def intersect(
        self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray | float = np.inf
    ) -> Hits:
        """Nearest hit of each ray with distance in (0, t_max]."""
        o, d = _check_rays(origins, directions)
        n = o.shape[0]
        tmax = np.broadcast_to(np.asarray(t_max, dtype=np.float64), (n,))
        distance = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        if self.n_faces == 0 or n == 0:
            return Hits(distance, face, np.zeros((n, 3)))
        v0 = self._tri[:, 0]
        e1 = self._tri[:, 1] - v0
        e2 = self._tri[:, 2] - v0
        rays_per_chunk = max(1, self._chunk // self.n_faces)
        for lo in range(0, n, rays_per_chunk):
            sl = slice(lo, min(n, lo + rays_per_chunk))
            dd = d[sl, None, :]
            p = np.cross(dd, e2[None])
            det = np.einsum("rfk,fk->rf", p, e1)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                s = o[sl, None, :] - v0[None]
                u = np.einsum("rfk,rfk->rf", s, p) * inv
                q = np.cross(s, e1[None])
                v = np.einsum("rk,rfk->rf", d[sl], q) * inv
                t = np.einsum("rfk,fk->rf", q, e2) * inv
            ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
            ok &= t <= tmax[sl, None]
            t = np.where(ok, t, np.inf)
            best = np.argmin(t, axis=1)
            bt = t[np.arange(best.size), best]
            hit = np.isfinite(bt)
            distance[sl] = bt
            face[sl] = np.where(hit, best, -1)
        ng = np.cross(e1, e2)
        ng /= np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-30)
        normal = np.where((face >= 0)[:, None], ng[np.maximum(face, 0)], 0.0)
        return Hits(distance, face, normal)


def make_caster(meshes: Sequence[Mesh], backend: str = "embree") -> EmbreeCaster | NumpyCaster:
    """A caster over ``meshes``: ``embree`` (default) or ``numpy`` (oracle, slow)."""
    if backend == "embree":
        return EmbreeCaster(meshes)
    if backend == "numpy":
        return NumpyCaster(meshes)
    raise VinelprError(f"unknown ray-casting backend {backend!r}; use 'embree' or 'numpy'")
