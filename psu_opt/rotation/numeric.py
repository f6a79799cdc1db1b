"""Rotations as NumPy arrays, batched over a leading axis: the numeric twins of
:mod:`psu_opt.rotation.symbolic` (same names, same formulas), plus rotation distances
and the degree conventions of the files.
"""

from __future__ import annotations

import math

import numpy as np

_AXES = ("x", "y", "z")


def matrix_from_angle(axis: str, angle) -> np.ndarray:
    """Elementary rotation about ``axis`` ('x', 'y' or 'z'): a float -> (3, 3), an array (...) of
    angles in rad -> (..., 3, 3)."""
    if axis not in _AXES:
        raise ValueError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
    if np.ndim(angle) == 0:
        # One angle: math's cos and sin, as every scalar caller has always used.
        c, s = math.cos(angle), math.sin(angle)
        z, o = 0.0, 1.0
        stack = np.array
    else:
        a = np.asarray(angle, dtype=float)
        c, s = np.cos(a), np.sin(a)
        z, o = np.zeros_like(a), np.ones_like(a)

        def stack(rows):
            return np.stack([np.stack(r, -1) for r in rows], -2)
    if axis == "x":
        return stack([[o, z, z], [z, c, -s], [z, s, c]])
    if axis == "y":
        return stack([[c, z, s], [z, o, z], [-s, z, c]])
    return stack([[c, -s, z], [s, c, z], [z, z, o]])


def matrix_from_euler_xyz(a, b, g) -> np.ndarray:
    """Rx(a) Ry(b) Rz(g): the small-rotation convention of the catalog's errors, the measured
    frame and the registration correction."""
    return matrix_from_angle("x", a) @ matrix_from_angle("y", b) @ matrix_from_angle("z", g)


def matrix_from_angles(angles_rad: np.ndarray) -> np.ndarray:
    """(N, 3) angles (psi, theta, phi) in rad -> (N, 3, 3) rotations, Eq. (1)."""
    a = np.atleast_2d(np.asarray(angles_rad, dtype=float))
    psi, theta, phi = a[:, 0], a[:, 1], a[:, 2]
    return matrix_from_angle("z", psi) @ matrix_from_angle("y", theta) @ matrix_from_angle("z", phi - psi)


def angles_from_matrix(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) angles in rad, the quadrant-safe form of Eq. (38)."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    theta = np.arctan2(np.hypot(R[:, 0, 2], R[:, 1, 2]), R[:, 2, 2])
    psi = np.arctan2(R[:, 1, 2], R[:, 0, 2])
    phi = np.arctan2(R[:, 1, 0] - R[:, 0, 1], R[:, 0, 0] + R[:, 1, 1])
    return np.stack([psi, theta, phi], axis=1)


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3): [v x], so that skew(v) @ u = v x u."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def vee(M: np.ndarray) -> np.ndarray:
    """(N, 3, 3[, ...]) -> (N, 3[, ...]): vee of the skew part.

    For a rotation it is sin(angle) times the axis, the rotation vector to first order. Trailing
    axes after the two matrix axes are carried along (one vee per column of a derivative).
    """
    M = np.asarray(M)
    return 0.5 * np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], axis=1)


def cayley(w: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors -> (..., 3, 3) Cayley rotations (equal to Exp to first order)."""
    w = np.asarray(w)
    W = skew(w)
    f = 4.0 / (4.0 + np.einsum("...i,...i->...", w, w))
    return np.eye(3) + f[..., None, None] * (W + W @ W / 2)


def rotation_vector_from_matrix(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) rotation vectors (exact log map; angles below pi)."""
    R = np.asarray(R).reshape(-1, 3, 3)
    v = vee(R)
    s = np.linalg.norm(v, axis=1)
    c = 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)
    ang = np.arctan2(s, c)
    factor = np.where(s > 1e-12, ang / np.maximum(s, 1e-300), 1.0 + s ** 2 / 6.0)
    return v * factor[:, None]


def geodesic_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle of Ra^T Rb in rad, (N,), computed with atan2 so it is exact near zero.

    This is acos((tr(Ra^T Rb) - 1) / 2) without the loss of precision acos has near 1.
    """
    M = np.swapaxes(np.asarray(Ra, dtype=float).reshape(-1, 3, 3), 1, 2) @ np.asarray(Rb, dtype=float).reshape(-1, 3, 3)
    s = np.linalg.norm(vee(M), axis=1)
    c = 0.5 * (np.trace(M, axis1=1, axis2=2) - 1.0)
    return np.arctan2(s, c)


def angle_errors_deg(R: np.ndarray, R_err: np.ndarray) -> np.ndarray:
    """(P, 3) wrapped differences (dpsi, dtheta, dphi) in deg between actual and nominal."""
    a0, a1 = angles_from_matrix(R), angles_from_matrix(R_err)
    return np.degrees((a1 - a0 + np.pi) % (2 * np.pi) - np.pi)


def wrap_deg(x: np.ndarray, low: float = -180.0) -> np.ndarray:
    """Wrap angles in degrees into [low, low + 360)."""
    return (np.asarray(x, dtype=float) - low) % 360.0 + low


def angles_deg_for_output(angles_rad: np.ndarray) -> np.ndarray:
    """(N, 3) angles in rad -> degrees as written to files: psi in [0, 360), phi in [-180, 180)."""
    out = np.degrees(angles_rad)
    out[:, 0] = wrap_deg(out[:, 0], 0.0)
    out[:, 2] = wrap_deg(out[:, 2], -180.0)
    return out


def angles_text(angles_rad) -> str:
    """'psi=…, theta=…, phi=… deg' of one pose's (psi, theta, phi) in rad, for messages."""
    a = np.degrees(np.asarray(angles_rad, dtype=float))
    return f"psi={a[0]:.4f}, theta={a[1]:.4f}, phi={a[2]:.4f} deg"
