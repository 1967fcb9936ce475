"""Quaternion and rotation helpers; the only module that touches scipy's ``Rotation``.

Quaternions are scalar-first ``(w, x, y, z)`` (see :mod:`sweepmap.conventions`); scipy is
scalar-last, so every crossing goes through :func:`to_scipy` / :func:`from_scipy`.
Euler angles are the aerospace z-y-x sequence (yaw about site up, counter-clockwise from
+easting, then pitch about the new y, then roll about the new x). With the body axes x forward,
y left, z up, positive pitch lowers the nose (+x) and positive roll raises the left side (+y);
see ``docs/conventions.md``.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

FloatArray = NDArray[np.float64]


def to_scipy(quat: ArrayLike) -> Rotation:
    """scipy Rotation from scalar-first quaternion(s) of shape (4,) or (N, 4)."""
    q = np.asarray(quat, dtype=float)
    return Rotation.from_quat(np.roll(q, -1, axis=-1))


def from_scipy(rot: Rotation) -> FloatArray:
    """Scalar-first quaternion(s) (4,) or (N, 4) with w >= 0 of a scipy Rotation."""
    q = np.roll(rot.as_quat(), 1, axis=-1)
    return np.where(q[..., :1] < 0, -q, q)


def quat_multiply(p: ArrayLike, q: ArrayLike) -> FloatArray:
    """Hamilton product ``p * q`` of scalar-first quaternions, broadcasting over leading axes."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q: ArrayLike) -> FloatArray:
    """Conjugate (inverse for unit quaternions) of scalar-first quaternion(s)."""
    out = np.array(q, dtype=float, copy=True)
    out[..., 1:] *= -1.0
    return out


def quat_normalize(q: ArrayLike) -> FloatArray:
    """Unit quaternion(s) with a non-negative scalar part."""
    arr = np.asarray(q, dtype=float)
    arr = arr / np.linalg.norm(arr, axis=-1, keepdims=True)
    return np.where(arr[..., :1] < 0, -arr, arr)


def rotate(quat_ab: ArrayLike, v_b: ArrayLike) -> FloatArray:
    """Rotate vectors from frame b to frame a: ``v_a = R(quat_ab) v_b``; shapes broadcast."""
    return np.asarray(to_scipy(quat_ab).apply(np.asarray(v_b, dtype=float)))


def as_matrix(quat_ab: ArrayLike) -> FloatArray:
    """Direction cosine matrix (3, 3) or (N, 3, 3) of scalar-first quaternion(s)."""
    return np.asarray(to_scipy(quat_ab).as_matrix())


def from_matrix(matrix: ArrayLike) -> FloatArray:
    """Scalar-first quaternion(s) of rotation matrices (3, 3) or (N, 3, 3)."""
    return from_scipy(Rotation.from_matrix(np.asarray(matrix, dtype=float)))


def from_euler(yaw: ArrayLike, pitch: ArrayLike, roll: ArrayLike) -> FloatArray:
    """quat_nb from z-y-x Euler angles [rad]: yaw about site up (counter-clockwise from
    +easting), then pitch about the new y, then roll about the new x."""
    angles = np.stack(np.broadcast_arrays(yaw, pitch, roll), axis=-1).astype(float)
    return from_scipy(Rotation.from_euler("ZYX", angles))


def to_euler(quat_nb: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(yaw, pitch, roll) [rad] of quat_nb, inverse of :func:`from_euler`.

    At pitch = +-90 deg (gimbal lock) yaw and roll are not separable; roll is then set to 0.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        e = to_scipy(quat_nb).as_euler("ZYX")
    return e[..., 0], e[..., 1], e[..., 2]


def from_rotvec(rotvec: ArrayLike) -> FloatArray:
    """Scalar-first quaternion(s) of rotation vector(s) [rad], (3,) or (N, 3)."""
    return from_scipy(Rotation.from_rotvec(np.asarray(rotvec, dtype=float)))


def to_rotvec(quat: ArrayLike) -> FloatArray:
    """Rotation vector(s) [rad] of scalar-first quaternion(s)."""
    return np.asarray(to_scipy(quat).as_rotvec())


def angle_between(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Rotation angle [rad] of ``conj(q1) * q2``, elementwise."""
    d = quat_multiply(quat_conjugate(q1), q2)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))
