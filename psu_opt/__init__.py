"""psu_opt: kinematic calibration of the 3-PSU&S rotational parallel manipulator.

Internally every length is in millimetres and every angle in radians; degrees appear only at the
edges (config files, CSV files, reports), and every such name carries its unit.
"""

from psu_opt.exceptions import (ChainNotClosed, InputError, NoConvergence, NumericalFailure, SingularDesign,
                                UnreachablePose)

__all__ = ["ChainNotClosed", "InputError", "NoConvergence", "NumericalFailure", "SingularDesign", "UnreachablePose"]
__version__ = "0.1.0"
