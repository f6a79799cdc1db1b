"""Measurement pose planning by optimal experiment design, with certificates.

- ``criteria``: the D, A, E and K criteria, whitening, and the bounds that certify a design;
- ``fast``: the D-optimal design without a conic solver, and the multiplicative peer;
- ``conic``: every criterion as a cvxpy problem (Clarabel, SCS as the recorded fallback);
- ``rounding``: N distinct poses from an approximate design, by exchanges;
- ``planner``: candidates, the certified design, and the Plan ``psu-opt plan`` writes.
"""

from psu_opt.design.conic import DesignSolve, optimal_weights, solve_design
from psu_opt.setup_records import CRITERIA
from psu_opt.design.criteria import Certificate, certify, criterion_value, information, whiten, whiten_rows
from psu_opt.design.planner import PLAN_STEPS, Plan, approximate_design, candidate_rows, plan_poses
from psu_opt.design.rounding import round_design

__all__ = ["CRITERIA", "PLAN_STEPS", "Certificate", "DesignSolve", "Plan", "approximate_design", "candidate_rows",
           "certify", "criterion_value", "information", "optimal_weights", "plan_poses", "round_design",
           "solve_design", "whiten", "whiten_rows"]
