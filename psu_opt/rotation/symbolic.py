"""Rotations as CasADi SX expressions: the symbolic twins of :mod:`psu_opt.rotation.numeric`.

A function here and its NumPy twin carry the same name and follow the same formula; the NumPy
ones are batched over a leading axis.
"""

from __future__ import annotations

import casadi as cs


def matrix_from_angle(axis: str, angle):
    """3x3 elementary rotation about ``axis`` ('x', 'y' or 'z') by ``angle`` rad (SX)."""
    c, s = cs.cos(angle), cs.sin(angle)
    if axis == "x":
        return cs.vertcat(cs.horzcat(1, 0, 0), cs.horzcat(0, c, -s), cs.horzcat(0, s, c))
    if axis == "y":
        return cs.vertcat(cs.horzcat(c, 0, s), cs.horzcat(0, 1, 0), cs.horzcat(-s, 0, c))
    if axis == "z":
        return cs.vertcat(cs.horzcat(c, -s, 0), cs.horzcat(s, c, 0), cs.horzcat(0, 0, 1))
    raise ValueError(f"axis must be 'x', 'y' or 'z', got {axis!r}")


def matrix_from_euler_xyz(a, b, g):
    """Rx(a) Ry(b) Rz(g) (SX): the small-rotation convention of the catalog's errors, the measured
    frame and the registration correction."""
    return matrix_from_angle("x", a) @ matrix_from_angle("y", b) @ matrix_from_angle("z", g)


def matrix_from_angles(angles):
    """R(psi, theta, phi) = Rz(psi) Ry(theta) Rz(phi - psi), Eq. (1), of a 3-vector of angles in rad."""
    psi, theta, phi = angles[0], angles[1], angles[2]
    return matrix_from_angle("z", psi) @ matrix_from_angle("y", theta) @ matrix_from_angle("z", phi - psi)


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


def skew(v):
    """[v x] as a 3x3 SX matrix."""
    return cs.vertcat(cs.horzcat(0, -v[2], v[1]), cs.horzcat(v[2], 0, -v[0]), cs.horzcat(-v[1], v[0], 0))


def vee(M):
    """vee of the skew part of a 3x3 SX matrix: (M32 - M23, M13 - M31, M21 - M12) / 2."""
    return 0.5 * cs.vertcat(M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1])


def cayley(w):
    """Cayley map of the rotation vector ``w``: exact rotation, equal to Exp(w) to first order.

    Smooth everywhere (no sin(x)/x), which keeps Newton steps and automatic derivatives clean.
    """
    W = skew(w)
    return cs.SX.eye(3) + (4.0 / (4.0 + cs.dot(w, w))) * (W + W @ W / 2)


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
