"""Tilt-and-torsion rotations (Eq. 1, 38), elementary rotations, and rotation distances.

Two modules, one per representation of the numbers, with the same names and formulas:
:mod:`~psu_opt.rotation.symbolic` (CasADi SX, for the named Functions) and
:mod:`~psu_opt.rotation.numeric` (NumPy, batched, for the edges). Conversions are named
``x_from_y``; an elementary rotation is ``matrix_from_angle(axis, angle)`` in both.

The names below are the ones this package has always exported: the unsuffixed ones are the
symbolic forms, the ``*_np`` ones the numeric twins.
"""

from psu_opt.rotation import numeric, symbolic
from psu_opt.rotation.numeric import angle_errors_deg, angles_deg_for_output, angles_text, wrap_deg
from psu_opt.rotation.numeric import angles_from_matrix as angles_from_matrix_np
from psu_opt.rotation.numeric import cayley as cayley_np
from psu_opt.rotation.numeric import geodesic_angle as geodesic_angle_np
from psu_opt.rotation.numeric import matrix_from_angle as rot_np
from psu_opt.rotation.numeric import matrix_from_angles as matrix_from_angles_np
from psu_opt.rotation.numeric import matrix_from_euler_xyz as frame_rotation_np
from psu_opt.rotation.numeric import rotation_vector_from_matrix as rotation_vector_np
from psu_opt.rotation.numeric import skew as skew_np
from psu_opt.rotation.numeric import vee as vee_np
from psu_opt.rotation.symbolic import (angles_from_matrix, cayley, matrix_from_angle, matrix_from_angles, matrix_from_euler_xyz, matrix_from_r9, r9_from_matrix, skew, vee, vee_rotation_error)

__all__ = [
    "numeric", "symbolic",
    "angle_errors_deg", "angles_deg_for_output", "angles_text", "wrap_deg",
    "angles_from_matrix_np", "cayley_np", "geodesic_angle_np", "rot_np", "matrix_from_angles_np",
    "frame_rotation_np", "rotation_vector_np", "skew_np", "vee_np",
    "angles_from_matrix", "cayley", "matrix_from_angle", "matrix_from_angles", "matrix_from_euler_xyz",
    "matrix_from_r9", "r9_from_matrix", "skew", "vee", "vee_rotation_error",
]
