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


def _check_rays(origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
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

    def intersect(
        self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray | float = np.inf
    ) -> Hits:
        """Nearest hit of each ray with distance in (0, t_max]."""
        o, d = _check_rays(origins, directions)
        n = o.shape[0]
        tmax = np.broadcast_to(np.asarray(t_max, dtype=np.float64), (n,))
        distance = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        normal = np.zeros((n, 3))
        if n == 0 or not self._geom_offset:
            return Hits(distance, face, normal)
        limit = np.minimum(tmax, 1e30).astype(np.float32)
        active = limit > 0
        out = self._scene.run(
            np.ascontiguousarray(o[active], dtype=np.float32),
            np.ascontiguousarray(d[active], dtype=np.float32),
            dists=np.ascontiguousarray(limit[active]),
            output=1,
        )
        geom = out["geomID"].astype(np.int64)
        ok = geom >= 0
        idx = np.flatnonzero(active)[ok]
        distance[idx] = out["tfar"][ok]
        face[idx] = self._geom_offset_arr[geom[ok]] + out["primID"][ok]
        ng = out["Ng"][ok].astype(np.float64)
        normal[idx] = ng / np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-30)
        return Hits(distance, face, normal)


class NumpyCaster:
    """Brute-force Moller-Trumbore over every ray-triangle pair; a test oracle only."""

    def __init__(self, meshes: Sequence[Mesh], chunk: int = 4_000_000) -> None:
        tris = [m.triangles() for m in meshes if m.n_faces]
        self._tri = np.concatenate(tris) if tris else np.zeros((0, 3, 3))
        self.n_faces = int(self._tri.shape[0])
        self._chunk = chunk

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
