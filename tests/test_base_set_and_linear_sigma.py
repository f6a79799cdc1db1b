"""Issue 27, items 4 and 5: the base set is the design's, and linear's sigma from the data alone.

(a) Which parameters are estimated follows from the poses alone (the nominal forward solutions of
    the actuator values): two campaigns on the same poses, with different noise, estimate the same
    base set, for orientation-only and mixed data (whose Jacobian involves the measured rotation).
(b) ``--method linear``: ``std_without_prior`` is the data-alone covariance (A^T A)^-1 on the base
    set, not Tikhonov's regularised one; its poorly determined count agrees with the nonlinear
    method's, both from the data alone.
"""

import numpy as np
import pytest

from psu_opt.config import load_config
from psu_opt.identification import identify
from psu_opt.identification.calibrate import POOR_FACTOR
from psu_opt.identification.problem import CalibrationProblem
from psu_opt.mechanisms import build_catalog
from psu_opt.measurement import simulate
from tests.conftest import PAPER_CONFIG, TABLE5_GIVEN, with_identification, workspace_poses

DRAWS = 10


def _base_sets(cfg, d, kind, eps):
    """The base set ``identify`` estimates, over DRAWS noise draws at the same poses ``d``."""
    sets = set()
    for seed in range(DRAWS):
        meas = simulate(cfg, d, eps, np.random.default_rng(seed), kind=kind)
        fit = identify(cfg, meas, "linear")
        sets.add(tuple(fit.identifiability.base))
    return sets


#: Table 5's errors, less what each kind cannot see, with the measured frame's rotation (orientation)
#: or more target offsets (mixed): sets with two null directions, where pivoting on the measured
#: rotations chose dd_2 or dd_3 (orientation), lc_T2_z or lc_T3_z (mixed) by the noise.
SETS = {"orientation": tuple(n for n in TABLE5_GIVEN if not n.startswith("lc_")) + ("frame_a", "frame_b", "frame_g"),
        "mixed": tuple(TABLE5_GIVEN) + ("lc_T2_x", "lc_T2_y", "lc_T2_z", "lc_T3_x", "lc_T3_y", "lc_T3_z",
                                        "frame_a", "frame_b", "frame_g")}


@pytest.mark.parametrize("kind, n_poses", [("orientation", 16), ("mixed", 12)])
def test_the_same_poses_give_the_same_base_set_for_every_noise_draw(kind, n_poses):
    cfg = with_identification(load_config(PAPER_CONFIG), parameters=SETS[kind])
    cat = build_catalog(cfg)
    d = workspace_poses(cfg, n_poses, 3)
    sets = _base_sets(cfg, d, kind, cat.vector(TABLE5_GIVEN))
    assert len(sets) == 1, f"{len(sets)} different base sets over {DRAWS} draws: " + \
        str(sorted(set.union(*map(set, sets)) - set.intersection(*map(set, sets))))
    # ... and it is the design's: that of noiseless readings of the nominal machine at those poses.
    clean = simulate(cfg, d, np.zeros(len(cat)), np.random.default_rng(0), kind=kind, noise_std_mm=0.0)
    assert sets == {tuple(identify(cfg, clean, "linear").identifiability.base)}


def _data_alone_std(cfg, meas, base):
    """sigma of the base set from the data alone, computed here from the linear model's Jacobian:
    sqrt(diag((A^T A)^-1)) with A = H[:, base] diag(tol), in catalog units."""
    pr = CalibrationProblem(cfg, meas)
    idx = [pr.names.index(b) for b in base]
    A = pr.linear_jacobian()[:, idx] * pr.tol[idx]
    cov = np.linalg.inv(A.T @ A)
    return dict(zip(base, np.sqrt(np.diag(cov)) * pr.tol[idx] / pr.user_scale[idx])), np.sqrt(np.diag(cov))


def test_linear_std_without_prior_is_the_data_alone_covariance():
    cfg = load_config(PAPER_CONFIG)
    cat = build_catalog(cfg)
    d = workspace_poses(cfg, 12, 5)
    meas = simulate(cfg, d, cat.vector(TABLE5_GIVEN), np.random.default_rng(7))
    lin = identify(cfg, meas, "linear")
    base = lin.identifiability.base
    expect, in_tol = _data_alone_std(cfg, meas, base)
    got = np.array([lin.std_without_prior[b] for b in base])
    np.testing.assert_allclose(got, [expect[b] for b in base], rtol=1e-6)
    # The regularised sigma is another figure, smaller where the regularisation acts.
    std = np.array([lin.std[b] for b in base])
    assert np.all(std <= got * (1 + 1e-9)) and np.sum(std < 0.99 * got) >= len(base) // 2
    assert "Tikhonov" in lin.solver.std_is and "std_without_prior" in lin.solver.std_is
    assert lin.model.record["solver"]["std_is"] == lin.solver.std_is
    # Poorly determined: what the data alone leave open, for linear as for nonlinear.
    poor_lin = {b for b, s in zip(base, in_tol) if s > POOR_FACTOR}
    assert set(lin.poorly_determined) == poor_lin and poor_lin
    non = identify(cfg, meas, "nonlinear")
    assert non.identifiability.base == base
    assert abs(len(non.poorly_determined) - len(lin.poorly_determined)) <= 2, \
        (len(lin.poorly_determined), len(non.poorly_determined))
