"""Tilt-and-torsion rotations (Eq. 1, 38), elementary rotations, and rotation distances.

Two modules, one per representation of the numbers, with the same names and formulas:
:mod:`~psu_opt.rotation.symbolic` (CasADi SX, for the named Functions) and
:mod:`~psu_opt.rotation.numeric` (NumPy, batched, for the edges). Conversions are named
``x_from_y``; an elementary rotation is ``matrix_from_angle(axis, angle)`` in both.

The package exports the symbolic forms by their names; their numeric twins, of the same names,
are :mod:`~psu_opt.rotation.numeric`'s (``numeric.skew``), with no second alias.
"""

from psu_opt.rotation import numeric, symbolic
from psu_opt.rotation.numeric import angle_errors_deg, angles_deg_for_output, angles_text, wrap_deg
from psu_opt.rotation.symbolic import (angles_from_matrix, cayley, matrix_from_angle, matrix_from_angles, matrix_from_euler_xyz, matrix_from_r9, r9_from_matrix, skew, vee, vee_rotation_error)

__all__ = [
    "numeric", "symbolic",
    "angle_errors_deg", "angles_deg_for_output", "angles_text", "wrap_deg",
    "angles_from_matrix", "cayley", "matrix_from_angle", "matrix_from_angles", "matrix_from_euler_xyz",
    "matrix_from_r9", "r9_from_matrix", "skew", "vee", "vee_rotation_error",
]
