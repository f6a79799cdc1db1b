"""Tilt-and-torsion rotations (Eq. 1, 38), elementary transforms, and rotation distances.

Symbolic forms take and return CasADi SX; the ``*_np`` forms are batched NumPy twins used at
the edges (CSV output, tests). Both follow the same formulas.
"""

from __future__ import annotations

import math

import casadi as cs
import numpy as np


def rot_x(a):
    """3x3 rotation about x by ``a`` rad (SX)."""
    c, s = cs.cos(a), cs.sin(a)
    return cs.vertcat(cs.horzcat(1, 0, 0), cs.horzcat(0, c, -s), cs.horzcat(0, s, c))


def rot_y(a):
    c, s = cs.cos(a), cs.sin(a)
    return cs.vertcat(cs.horzcat(c, 0, s), cs.horzcat(0, 1, 0), cs.horzcat(-s, 0, c))


def rot_z(a):
    c, s = cs.cos(a), cs.sin(a)
    return cs.vertcat(cs.horzcat(c, -s, 0), cs.horzcat(s, c, 0), cs.horzcat(0, 0, 1))


def skew(v):
    """[v x] as a 3x3 SX matrix."""
    return cs.vertcat(cs.horzcat(0, -v[2], v[1]), cs.horzcat(v[2], 0, -v[0]), cs.horzcat(-v[1], v[0], 0))


def cayley(w):
    """Cayley map of the rotation vector ``w``: exact rotation, equal to Exp(w) to first order.

    Smooth everywhere (no sin(x)/x), which keeps Newton steps and automatic derivatives clean.
    """
    W = skew(w)
    return cs.SX.eye(3) + (4.0 / (4.0 + cs.dot(w, w))) * (W + W @ W / 2)


def matrix_from_angles(psi, theta, phi):
    """R(psi, theta, phi) = Rz(psi) Ry(theta) Rz(phi - psi), Eq. (1)."""
    return rot_z(psi) @ rot_y(theta) @ rot_z(phi - psi)


def angles_from_matrix(R):
    """(psi, theta, phi) from a rotation matrix, the quadrant-safe form of Eq. (38).

    theta = atan2(hypot(R13, R23), R33) equals acos(R33) but keeps full precision near 0;
    phi = atan2(R21 - R12, R11 + R22) equals psi + atan2(R32, -R31) for theta > 0 and stays
    defined at theta = 0, where R = Rz(phi). At theta = 0, psi is undefined and returned as 0.
    """
    theta = cs.atan2(cs.sqrt(R[0, 2] ** 2 + R[1, 2] ** 2), R[2, 2])
    psi = cs.atan2(R[1, 2], R[0, 2])
    phi = cs.atan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1])
    return cs.vertcat(psi, theta, phi)


def vee(M):
    """vee of the skew part of a 3x3 SX matrix: (M32 - M23, M13 - M31, M21 - M12) / 2."""
    return 0.5 * cs.vertcat(M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1])


def vee_rotation_error(Ra, Rb):
    """Small-angle rotation vector of Rb relative to Ra, in base axes: vee(skew part of Rb Ra^T).

    Zero exactly when Ra == Rb; equal to the rotation vector to first order.
    """
    return vee(Rb @ Ra.T)


def r9_from_matrix(R):
    """Row-major 9-vector of a 3x3 SX matrix (the layout NumPy's reshape(-1, 9) uses)."""
    return cs.reshape(R.T, 9, 1)


def matrix_from_r9(r):
    """Inverse of :func:`r9_from_matrix`."""
    return cs.reshape(r, 3, 3).T


# ---- NumPy twins -------------------------------------------------------------------------

def matrix_from_angles_np(angles_rad: np.ndarray) -> np.ndarray:
    """(N, 3) angles (psi, theta, phi) in rad -> (N, 3, 3) rotations, Eq. (1)."""
    a = np.atleast_2d(np.asarray(angles_rad, dtype=float))
    psi, theta, phi = a[:, 0], a[:, 1], a[:, 2]
    return _rz(psi) @ _ry(theta) @ _rz(phi - psi)


def angles_from_matrix_np(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) angles in rad, same formulas as :func:`angles_from_matrix`."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    theta = np.arctan2(np.hypot(R[:, 0, 2], R[:, 1, 2]), R[:, 2, 2])
    psi = np.arctan2(R[:, 1, 2], R[:, 0, 2])
    phi = np.arctan2(R[:, 1, 0] - R[:, 0, 1], R[:, 0, 0] + R[:, 1, 1])
    return np.stack([psi, theta, phi], axis=1)


def skew_np(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3): [v x], so that skew_np(v) @ u = v x u."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def vee_np(M: np.ndarray) -> np.ndarray:
    """(N, 3, 3[, ...]) -> (N, 3[, ...]): vee of the skew part, the NumPy twin of :func:`vee`.

    For a rotation it is sin(angle) times the axis, the rotation vector to first order. Trailing
    axes after the two matrix axes are carried along (one vee per column of a derivative).
    """
    M = np.asarray(M)
    return 0.5 * np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], axis=1)


def rotation_vector_np(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) rotation vectors (exact log map; angles below pi)."""
    R = np.asarray(R).reshape(-1, 3, 3)
    v = vee_np(R)
    s = np.linalg.norm(v, axis=1)
    c = 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)
    ang = np.arctan2(s, c)
    factor = np.where(s > 1e-12, ang / np.maximum(s, 1e-300), 1.0 + s ** 2 / 6.0)
    return v * factor[:, None]


def angle_errors_deg(R: np.ndarray, R_err: np.ndarray) -> np.ndarray:
    """(P, 3) wrapped differences (dpsi, dtheta, dphi) in deg between actual and nominal."""
    a0, a1 = angles_from_matrix_np(R), angles_from_matrix_np(R_err)
    return np.degrees((a1 - a0 + np.pi) % (2 * np.pi) - np.pi)


def cayley_np(w: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors -> (..., 3, 3) Cayley rotations (equal to Exp to first order)."""
    w = np.asarray(w)
    W = skew_np(w)
    f = 4.0 / (4.0 + np.einsum("...i,...i->...", w, w))
    return np.eye(3) + f[..., None, None] * (W + W @ W / 2)


def geodesic_angle_np(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle of Ra^T Rb in rad, (N,), computed with atan2 so it is exact near zero.

    This is acos((tr(Ra^T Rb) - 1) / 2) without the loss of precision acos has near 1.
    """
    M = np.swapaxes(np.asarray(Ra, dtype=float).reshape(-1, 3, 3), 1, 2) @ np.asarray(Rb, dtype=float).reshape(-1, 3, 3)
    s = np.linalg.norm(vee_np(M), axis=1)
    c = 0.5 * (np.trace(M, axis1=1, axis2=2) - 1.0)
    return np.arctan2(s, c)


def wrap_deg(x: np.ndarray, low: float = -180.0) -> np.ndarray:
    """Wrap angles in degrees into [low, low + 360)."""
    return (np.asarray(x, dtype=float) - low) % 360.0 + low


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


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


def rot_np(axis: str, a: float) -> np.ndarray:
    """3x3 elementary rotation about ``axis`` ('x', 'y' or 'z') by ``a`` rad."""
    c, s = math.cos(a), math.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def frame_rotation_np(a: float, b: float, g: float) -> np.ndarray:
    """Rx(a) Ry(b) Rz(g), the measured-frame rotation of the catalog's frame_* entries."""
    return rot_np("x", a) @ rot_np("y", b) @ rot_np("z", g)
