"""Ray casting: the Embree caster against the brute-force numpy oracle and hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.errors import VinelprError
from vinelpr.sim.meshing import (
    Mesh,
    boxes,
    cylinders,
    ellipsoids,
    height_field,
    leaf_triangles,
)
from vinelpr.sim.raycast import EmbreeCaster, NumpyCaster, make_caster


def _small_scene(rng: np.random.Generator) -> list[Mesh]:
    xs = np.linspace(-6.0, 6.0, 9)
    return [
        height_field(xs, xs, rng.normal(-2.0, 0.1, (9, 9))),
        cylinders(rng.uniform(-3, 3, (12, 3)), rng.uniform(-3, 3, (12, 3)), 0.15),
        boxes(rng.uniform(-4, 4, (4, 3)), rng.uniform(0.5, 2.0, (4, 3)), rng.uniform(0, 3, 4)),
        ellipsoids(rng.uniform(-3, 3, (4, 3)), rng.uniform(0.2, 0.6, (4, 3)), subdivisions=1),
        leaf_triangles(
            rng.uniform(-3, 3, (150, 3)), rng.normal(size=(150, 3)), rng.uniform(0, 6, 150), 0.05
        ),
    ]


def test_embree_matches_the_numpy_oracle_on_a_small_mesh() -> None:
    rng = np.random.default_rng(3)
    meshes = _small_scene(rng)
    origins = rng.uniform(-1, 1, (2500, 3))
    directions = rng.normal(size=(2500, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    fast = EmbreeCaster(meshes).intersect(origins, directions, 9.0)
    slow = NumpyCaster(meshes).intersect(origins, directions, 9.0)
    assert 0.3 < fast.hit.mean() < 0.95
    agree = fast.hit == slow.hit
    assert agree.mean() > 0.998  # a ray grazing a shared edge may differ
    both = fast.hit & slow.hit
    assert np.abs(fast.distance[both] - slow.distance[both]).max() < 1e-4
    same_face = fast.face[both] == slow.face[both]
    assert same_face.mean() > 0.995
    cos = np.abs(np.einsum("ij,ij->i", fast.normal[both], slow.normal[both]))
    assert np.all(cos[same_face] > 1 - 1e-5)
    assert np.all(fast.distance[both] <= 9.0)
    # the lean cast used by the renderer: same hits, |cos| between ray and surface normal
    for caster, hits in ((EmbreeCaster(meshes), fast), (NumpyCaster(meshes), slow)):
        distance, face, cos_inc = caster.cast(origins, directions, 9.0)
        np.testing.assert_array_equal(face, hits.face)
        np.testing.assert_allclose(distance, hits.distance, rtol=1e-6)
        expected = np.abs(np.einsum("ij,ij->i", hits.normal, directions))
        np.testing.assert_allclose(cos_inc, expected, atol=1e-5)
        assert np.all(cos_inc[~hits.hit] == 0) and np.all(np.isinf(distance[~hits.hit]))


def test_hit_distance_and_face_numbering_by_hand() -> None:
    # two unit squares facing the rays at z = 2 and z = 5 (two meshes)
    square = Mesh(
        np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float),
        np.array([[0, 1, 2], [0, 2, 3]]),
    )
    near = Mesh(square.vertices + np.array([0, 0, 2]), square.faces)
    far = Mesh(square.vertices + np.array([0, 0, 5]), square.faces)
    origins = np.array([[0.5, -0.5, 0.0], [-0.5, 0.5, 0.0], [3.0, 0.0, 0.0], [0.5, -0.5, 3.0]])
    up = np.tile([0.0, 0.0, 1.0], (4, 1))
    for caster in (EmbreeCaster([near, far]), NumpyCaster([near, far])):
        hits = caster.intersect(origins, up)
        np.testing.assert_allclose(hits.distance[[0, 1, 3]], [2.0, 2.0, 2.0], atol=1e-6)
        assert hits.face.tolist() == [0, 1, -1, 2]  # far mesh faces are numbered after near's
        assert np.isinf(hits.distance[2])
        np.testing.assert_allclose(np.abs(hits.normal[0]), [0, 0, 1], atol=1e-6)
        short = caster.intersect(origins, up, t_max=1.5)
        assert not short.hit.any()


def test_caster_rejects_bad_rays_and_backends() -> None:
    caster = make_caster([boxes(np.zeros((1, 3)), np.ones((1, 3)))])
    with pytest.raises(VinelprError, match="shape"):
        caster.intersect(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(VinelprError, match="backend"):
        make_caster([], backend="optix")
