"""Rigid transforms: validation and application to point arrays."""

from __future__ import annotations

import numpy as np

from vinelpr.errors import CalibrationError

__all__ = ["check_rigid_transform", "transform_points"]


def check_rigid_transform(matrix: object, name: str = "transform", tol: float = 1e-4) -> np.ndarray:
    """Return ``matrix`` as a float64 4x4 array after checking it is a rigid transform.

    Rigid means: finite, shape 4x4, rotation block with R^T R = I within ``tol``,
    det(R) = +1 within ``tol`` (no reflection), and last row exactly 0 0 0 1 (within
    ``tol``). Raises :class:`CalibrationError` naming ``name`` and the failed test.
    """
    try:
        array = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{name}: not a numeric matrix ({exc})") from exc
    if array.shape != (4, 4):
        raise CalibrationError(f"{name}: expected a 4x4 matrix, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise CalibrationError(f"{name}: matrix has non-finite entries (NaN or inf)")
    if not np.allclose(array[3], [0.0, 0.0, 0.0, 1.0], atol=tol, rtol=0.0):
        raise CalibrationError(f"{name}: last row must be 0 0 0 1, got {array[3].tolist()}")
    rotation = array[:3, :3]
    orthogonality = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if orthogonality > tol:
        raise CalibrationError(
            f"{name}: rotation block is not orthonormal (max |R^T R - I| = {orthogonality:.2e})"
        )
    determinant = float(np.linalg.det(rotation))
    if abs(determinant - 1.0) > tol:
        raise CalibrationError(f"{name}: rotation determinant is {determinant:.6f}, expected +1")
    return array


def transform_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to the x, y, z columns of ``points`` (other columns kept).

    Computed in float64 and returned in the input's float dtype.
    """
    out = np.array(points, copy=True)
    xyz = np.asarray(points[:, :3], dtype=np.float64)
    out[:, :3] = xyz @ matrix[:3, :3].T + matrix[:3, 3]
    return out
