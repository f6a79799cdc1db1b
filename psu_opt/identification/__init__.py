"""Identification of the geometric errors from tracker data (paper Sec. 5, Eq. 29-37)."""

from psu_opt.identification.calibrate import CalibrationResult, identify
from psu_opt.identification.identifiability import Identifiability, analyse
from psu_opt.identification.problem import CalibrationProblem

__all__ = ["CalibrationProblem", "CalibrationResult", "Identifiability", "analyse", "identify"]
