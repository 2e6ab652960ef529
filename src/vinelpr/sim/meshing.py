"""Triangle-mesh primitives, built in bulk: many cylinders, boxes or leaves per call.

Each function returns a :class:`Mesh` (vertices float64 (V, 3), faces int64 (F, 3)).
Nothing here is random: callers pass the sampled positions and sizes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Mesh",
    "boxes",
    "concat",
    "cylinders",
    "ellipsoids",
    "gable_roofs",
    "height_field",
    "leaf_triangles",
]


@dataclass(frozen=True)
class Mesh:
    """A triangle soup with shared vertices."""

    vertices: np.ndarray
    faces: np.ndarray

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @staticmethod
    def empty() -> Mesh:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))

    def triangles(self) -> np.ndarray:
        """Corner coordinates (F, 3, 3)."""
        return self.vertices[self.faces]


def concat(meshes: Sequence[Mesh]) -> Mesh:
    """Join meshes into one (faces re-indexed)."""
    meshes = [m for m in meshes if m.n_faces]
    if not meshes:
        return Mesh.empty()
    offsets = np.cumsum([0] + [m.vertices.shape[0] for m in meshes[:-1]])
    vertices = np.concatenate([m.vertices for m in meshes])
    faces = np.concatenate([m.faces + off for m, off in zip(meshes, offsets, strict=True)])
    return Mesh(vertices, faces)


def _basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to each (unit) row of ``axis`` and to each other."""
    ref = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(axis, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(axis, u)
    return u, v


def cylinders(
    p0: np.ndarray, p1: np.ndarray, radius: np.ndarray | float, sides: int = 8, caps: bool = True
) -> Mesh:
    """Prisms with ``sides`` faces around the segments p0[i] -> p1[i]."""
    p0 = np.atleast_2d(np.asarray(p0, dtype=np.float64))
    p1 = np.atleast_2d(np.asarray(p1, dtype=np.float64))
    n = p0.shape[0]
    if n == 0:
        return Mesh.empty()
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
    axis = p1 - p0
    length = np.linalg.norm(axis, axis=1, keepdims=True)
    if np.any(length <= 0):
        raise ValueError("cylinder with zero length")
    u, v = _basis(axis / length)
    angle = np.arange(sides) * (2.0 * np.pi / sides)
    ring = (
        np.cos(angle)[None, :, None] * u[:, None, :] + np.sin(angle)[None, :, None] * v[:, None, :]
    ) * r[:, None, None]
    vertices = np.concatenate([p0[:, None] + ring, p1[:, None] + ring], axis=1)  # (n, 2k, 3)
    j = np.arange(sides)
    jn = (j + 1) % sides
    faces = [np.stack([j, jn, j + sides], 1), np.stack([jn, jn + sides, j + sides], 1)]
    if caps:
        fan = np.arange(1, sides - 1)
        faces.append(np.stack([np.zeros_like(fan), fan + 1, fan], 1))
        faces.append(np.stack([np.full_like(fan, sides), fan + sides, fan + 1 + sides], 1))
    f = np.concatenate(faces)
    all_faces = f[None] + (np.arange(n) * 2 * sides)[:, None, None]
    return Mesh(vertices.reshape(-1, 3), all_faces.reshape(-1, 3))


_BOX_CORNERS = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
    dtype=np.float64,
)
_BOX_FACES = np.array(
    [
        [0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
        [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7],
    ]
)  # fmt: skip


def boxes(centre: np.ndarray, size: np.ndarray, yaw: np.ndarray | float = 0.0) -> Mesh:
    """Boxes standing on ``centre[:, 2]`` (bottom face), ``size`` = (dx, dy, dz), turned by yaw."""
    centre = np.atleast_2d(np.asarray(centre, dtype=np.float64))
    size = np.atleast_2d(np.asarray(size, dtype=np.float64))
    n = centre.shape[0]
    if n == 0:
        return Mesh.empty()
    yaw = np.broadcast_to(np.asarray(yaw, dtype=np.float64), (n,))
    local = (_BOX_CORNERS[None] - [0.5, 0.5, 0.0]) * size[:, None, :]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    vertices = np.stack([x, y, local[..., 2]], -1) + centre[:, None, :]
    faces = _BOX_FACES[None] + (np.arange(n) * 8)[:, None, None]
    return Mesh(vertices.reshape(-1, 3), faces.reshape(-1, 3))


def gable_roofs(
    centre: np.ndarray, size: np.ndarray, ridge_m: np.ndarray, yaw: np.ndarray | float = 0.0
) -> Mesh:
    """Gable roofs on top of boxes (same centre/size/yaw as :func:`boxes`), ridge along x."""
    centre = np.atleast_2d(np.asarray(centre, dtype=np.float64))
    size = np.atleast_2d(np.asarray(size, dtype=np.float64))
    n = centre.shape[0]
    if n == 0:
        return Mesh.empty()
    yaw = np.broadcast_to(np.asarray(yaw, dtype=np.float64), (n,))
    ridge = np.broadcast_to(np.asarray(ridge_m, dtype=np.float64), (n,))
    hx, hy, hz = size[:, 0] / 2, size[:, 1] / 2, size[:, 2]
    zr = hz + ridge
    zero = np.zeros(n)
    # eaves corners 0-3 at the wall top, ridge ends 4-5
    local = np.stack(
        [
            np.stack([-hx, -hy, hz], 1),
            np.stack([hx, -hy, hz], 1),
            np.stack([hx, hy, hz], 1),
            np.stack([-hx, hy, hz], 1),
            np.stack([-hx, zero, zr], 1),
            np.stack([hx, zero, zr], 1),
        ],
        axis=1,
    )
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    vertices = np.stack([x, y, local[..., 2]], -1) + centre[:, None, :]
    f = np.array([[0, 1, 5], [0, 5, 4], [2, 3, 4], [2, 4, 5], [0, 4, 3], [1, 2, 5]])
    faces = f[None] + (np.arange(n) * 6)[:, None, None]
    return Mesh(vertices.reshape(-1, 3), faces.reshape(-1, 3))


def height_field(xs: np.ndarray, ys: np.ndarray, z: np.ndarray) -> Mesh:
    """Regular grid surface: ``z[i, j]`` is the height at (xs[i], ys[j])."""
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    vertices = np.stack([X, Y, z], -1).reshape(-1, 3)
    nx, ny = X.shape
    i = (np.arange(nx - 1)[:, None] * ny + np.arange(ny - 1)[None, :]).ravel()
    faces = np.concatenate(
        [np.stack([i, i + ny, i + 1], 1), np.stack([i + 1, i + ny, i + ny + 1], 1)]
    )
    return Mesh(vertices, faces)


def leaf_triangles(
    centre: np.ndarray, normal: np.ndarray, spin: np.ndarray, area: np.ndarray | float
) -> Mesh:
    """Equilateral triangles of ``area`` centred on ``centre``, facing ``normal``.

    ``spin`` (radians) turns each triangle in its own plane. One triangle per leaf.
    """
    centre = np.atleast_2d(np.asarray(centre, dtype=np.float64))
    n = centre.shape[0]
    if n == 0:
        return Mesh.empty()
    normal = np.asarray(normal, dtype=np.float64)
    normal = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    u, v = _basis(normal)
    area = np.broadcast_to(np.asarray(area, dtype=np.float64), (n,))
    circumradius = np.sqrt(4.0 * area / np.sqrt(3.0)) / np.sqrt(3.0)
    angle = np.asarray(spin, dtype=np.float64)[:, None] + np.array([0.0, 2.0, 4.0]) * np.pi / 3.0
    vertices = centre[:, None, :] + circumradius[:, None, None] * (
        np.cos(angle)[..., None] * u[:, None, :] + np.sin(angle)[..., None] * v[:, None, :]
    )
    return Mesh(vertices.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3))


_OCTA_V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
_OCTA_F = np.array(
    [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
)


def _unit_sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    vertices, faces = _OCTA_V.copy(), _OCTA_F.copy()
    for _ in range(subdivisions):
        a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
        edges = np.concatenate([np.stack([a, b], 1), np.stack([b, c], 1), np.stack([c, a], 1)])
        edges = np.sort(edges, axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = vertices[unique[:, 0]] + vertices[unique[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inverse.reshape(3, -1) + vertices.shape[0]
        ab, bc, ca = m[0], m[1], m[2]
        vertices = np.concatenate([vertices, mid])
        faces = np.concatenate(
            [np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
        )
    return vertices, faces


def ellipsoids(centre: np.ndarray, radii: np.ndarray, subdivisions: int = 1) -> Mesh:
    """Axis-aligned ellipsoids from a subdivided octahedron (8 * 4**subdivisions faces each)."""
    centre = np.atleast_2d(np.asarray(centre, dtype=np.float64))
    n = centre.shape[0]
    if n == 0:
        return Mesh.empty()
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n, 3))
    unit_v, unit_f = _unit_sphere(subdivisions)
    vertices = centre[:, None, :] + unit_v[None] * radii[:, None, :]
    faces = unit_f[None] + (np.arange(n) * unit_v.shape[0])[:, None, None]
    return Mesh(vertices.reshape(-1, 3), faces.reshape(-1, 3))
