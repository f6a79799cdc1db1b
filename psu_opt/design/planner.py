"""``psu-opt plan``: candidate poses, the certified approximate design, rounding to N poses.

Each candidate pose k contributes rows A_k (three per target) of the whitened (by each reading's
covariance: the tracker's error model at the predicted reading, or sigma I), tolerance-scaled
linear screw model at the nominal pose (design at a model's errors: issue of a second round),
in the config's base parameters. D, A and E work in the coordinates where the uniform design
over the candidates has M = I (criteria.whiten_rows; D does not depend on them). K works in the
tolerance-scaled base parameters themselves, scaled by one number.

The approximate design:

- D by the fast path (fast.d_optimal), with Clarabel over all candidates as the recorded fallback
  when the fast path does not reach the target certificate;
- A, E and K by cvxpy (conic.solve_design) on a working set, all candidates when there are at most
  DIRECT_LIMIT: the certificate is then checked over all candidates, and the candidates that
  would improve the design most join the working set, until the certificate reaches the target
  or ROUNDS are done. K's lower eigenvalue constraint is whitened by the uniform design where the
  mechanism asks for it (Mechanism.k_design_whitened; conic.solve_design).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from psu_opt.compensation import commands
from psu_opt.config import Config
from psu_opt.design.conic import solve_design
from psu_opt.design.criteria import MEANING, augmentation_efficiency, blocks_of, certify, criterion_value, information, scores, whiten_rows
from psu_opt.design.fast import d_optimal, variances
from psu_opt.design.rounding import round_design
from psu_opt.exceptions import InputError, OptionError, SingularDesign, UnreachablePose
from psu_opt.identification import CalibrationProblem, analyse
from psu_opt.mechanisms import mechanism_of, nominal_kinematics, sample_poses
from psu_opt.measurement import PointMeasurements, measurement_model
from psu_opt.setup_records import CRITERIA

log = logging.getLogger("psu_opt.design")

#: The approximate efficiency the design aims to certify.
TARGET_EFFICIENCY = 0.999
#: Conic solves over all candidates up to this many; above, on a working set.
DIRECT_LIMIT = 300
#: Working-set rounds of the conic criteria.
ROUNDS = 5
#: The steps of :func:`plan_poses`, for a progress display.
PLAN_STEPS = ("candidate information", "design solve", "rounding", "comparison with random sets")
#: The step before them with a model (``plan --from-model``): its commands at the candidates.
MODEL_COMMANDS_STEP = "the model's commands at the candidates"


def spacing_conflicts(R: np.ndarray, min_deg: float | None) -> np.ndarray | None:
    """(K, K) whether two poses' orientations ``R`` (K, 3, 3) are closer (geodesic) than ``min_deg``;
    None without a limit. ``limits.min_spacing_deg`` is an angle for every mechanism: a 6-DOF
    machine's poses keep it between their orientations, whatever their positions."""
    if min_deg is None:
        return None
    tr = np.einsum("aij,bij->ab", R, R)
    ang = np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
    out = ang < min_deg
    np.fill_diagonal(out, False)
    return out


@dataclass(frozen=True)
class ApproximateDesign:
    """Weights over all candidates, their certified efficiency, and how they were found."""

    weights: np.ndarray
    certificate: object
    efficiency: float
    solver: str
    status: str
    fallback: str | None
    rounds: int
    working_set: int


def candidate_rows(config: Config, poses: np.ndarray, names=None, model=None, d_mm=None,
                   visible: np.ndarray | None = None) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Per-candidate rows (K, 3T, r) of the tolerance-scaled base set, the base names, and d (K, a)
    (``poses``: (K, k) in the mechanism's pose coordinates, internal units; a actuators).

    At the nominal machine the rows are the linear screw model's; at a calibrated ``model`` (a
    second round) they are the exact chain's Jacobian at its estimate, at the commands that make
    the model reach each pose (or ``d_mm`` where given). A target not ``visible`` (K, T) at a
    pose gives no rows there (zeros)."""
    kin = nominal_kinematics(config)
    if d_mm is None:
        d_mm = kin.inverse_poses(poses) if model is None else commands(model, poses,
                                                                              allow_outside_workspace=True)
    K, T = len(d_mm), len(config.tracker.target_names)
    # The rows are whitened by each reading's covariance: under the tracker's error model it
    # follows the beam to the predicted reading (the nominal machine's); isotropic noise needs none.
    if config.tracker.noise is None:
        xyz = np.zeros((K * T, 3))
    else:
        tracker = measurement_model(config)
        xyz = tracker.predict(d_mm, np.zeros(tracker.chain.n))[0].reshape(K * T, 3)
    meas = PointMeasurements(source="<candidates>", pose_ids=tuple(str(k) for k in range(K)),
                             pose_lines=np.arange(K), d_mm=d_mm, reading_pose=np.repeat(np.arange(K), T),
                             reading_target=np.tile(np.arange(T), K), xyz_mm=xyz,
                             reading_lines=np.arange(K * T), actuator_columns=mechanism_of(config).actuator_columns)
    frames = kin.pose_frames(poses)
    if model is None:
        pr = CalibrationProblem(config, meas, names, nominal=frames)
        H = H_base = pr.linear_jacobian()
    else:
        pr = CalibrationProblem(config, meas, names, nominal=frames, held=model)
        eps = model.eps[pr.index]
        H = pr.jacobian(eps, pr.evaluate(eps))
        # The base set as calibrate finds it (the linear model at the nominal machine): at the
        # estimate, errors that act only at second order would count as identifiable as well.
        H_base = CalibrationProblem(config, meas, names, nominal=frames).linear_jacobian()
    if visible is not None:
        H = H * np.repeat(visible.reshape(-1), 3)[:, None]
        H_base = H_base * np.repeat(visible.reshape(-1), 3)[:, None]
    idf = analyse(H_base, pr.names, pr.tol, pr.user_scale, config.identification.rank_rtol, pr.gauge_preference)
    base = np.array([pr.names.index(b) for b in idf.base], dtype=int)
    return (H[:, base] * pr.tol[base]).reshape(K, 3 * T, len(base)), idf.base, d_mm


def design_condition(config: Config, poses: np.ndarray, names=None) -> float:
    """cond(H) of the tolerance-scaled base Jacobian of these poses, as Plan.condition reports it."""
    rows = candidate_rows(config, poses, names)[0]
    return float(np.sqrt(np.linalg.cond(information(rows, np.ones(len(rows))))))


def criterion_rows(raw: np.ndarray, criterion: str) -> np.ndarray:
    """The rows a criterion works on: whitened for D, A and E; for K the tolerance-scaled rows
    divided by one number (sqrt of the uniform design's largest eigenvalue)."""
    if criterion != "K":
        return whiten_rows(raw)
    Mu = information(raw, np.full(len(raw), 1.0 / len(raw)))
    return raw / np.sqrt(np.linalg.eigvalsh(Mu)[-1])


def _pricing(rows, w, criterion, duals):
    """How much each candidate would improve the design: the criterion's gradient direction."""
    M = information(rows, w)
    lam, V = np.linalg.eigh(M)
    if criterion == "A":
        return scores(rows, (V / lam ** 2) @ V.T)
    if criterion == "E":
        return scores(rows, duals if duals is not None else np.outer(V[:, 0], V[:, 0]))
    Y, Z = duals if duals is not None else (np.outer(V[:, 0], V[:, 0]), np.outer(V[:, -1], V[:, -1]))
    return scores(rows, Y) / np.maximum(scores(rows, Z), 1e-300)


def _fast_d(rows: np.ndarray, target: float) -> ApproximateDesign:
    fast = d_optimal(rows, target)
    if fast.efficiency >= target:
        w = fast.weights
        return ApproximateDesign(w, certify(rows, w, "D"), fast.efficiency, "fast-D", "certified", None,
                                 fast.rounds, fast.working_set)
    fallback = (f"the fast D path reached {fast.efficiency:.4%} of the target {target:.1%} in {fast.rounds} "
                "rounds; solved by cvxpy over all candidates")
    log.warning("the D-optimal design: %s", fallback)
    sol = solve_design(blocks_of(rows), "D")
    cert = certify(rows, sol.weights, "D")
    return ApproximateDesign(sol.weights, cert, cert.efficiency(information(rows, sol.weights)), sol.solver,
                             sol.status, "; ".join(filter(None, [fallback, sol.fallback])), 1, len(rows))


def approximate_design(rows: np.ndarray, criterion: str, target: float = TARGET_EFFICIENCY,
                       whitened_k: bool = False) -> ApproximateDesign:
    """The certified approximate ``criterion``-optimal design over all candidate ``rows``.
    ``whitened_k``: K's lower eigenvalue constraint whitened by the uniform design (conic)."""
    if criterion == "D":
        return _fast_d(rows, target)
    K, m, r = rows.shape
    if K <= DIRECT_LIMIT:
        work = np.arange(K)
    else:  # start from the D-optimal design's neighbourhood: the largest variances there
        wd = d_optimal(rows, 0.99).weights
        work = np.sort(np.argsort(-variances(rows, wd))[: 3 * r])
    best = None
    for rnd in range(1, ROUNDS + 1):
        sol = solve_design(blocks_of(rows[work]), criterion, whitened=whitened_k)
        w = np.zeros(K)
        w[work] = sol.weights
        cert = certify(rows, w, criterion, sol.duals)
        eff = cert.efficiency(information(rows, w))
        if best is None or eff > best.efficiency:
            best = ApproximateDesign(w, cert, eff, sol.solver, sol.status, sol.fallback, rnd, len(work))
        if eff >= target or len(work) == K:
            break
        price = _pricing(rows, w, criterion, sol.duals)
        price[work] = -np.inf
        work = np.union1d(work, np.argsort(-price)[:r])
    if best.efficiency < target:
        log.warning("the %s-optimal design is certified at %.2f%% only (target %.1f%%; solver %s, %s)",
                    criterion, 100 * best.efficiency, 100 * target, best.solver, best.status)
    return best


@dataclass
class Plan:
    """Planned poses, their certificates, and how they compare with random ones."""

    poses: np.ndarray
    d_mm: np.ndarray
    criterion: str
    value: float
    random_values: np.ndarray
    #: sqrt(cond M) of the tolerance-scaled base information: cond(H) of the planned poses.
    condition: float
    random_condition: np.ndarray
    base: list[str]
    design: ApproximateDesign
    #: Lower bound on the N-pose design's efficiency against any N-pose design.
    efficiency: float
    candidates: int
    random_efficiency: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Poses kept from an earlier campaign (``fixed``), listed first in the output.
    fixed_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    fixed_d_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: (N, T) which targets the tracker sees at each planned pose.
    visible: np.ndarray | None = None
    target_names: tuple[str, ...] = ()
    from_model: str | None = None
    #: The config's ``limits`` section (as it reloads), or None without limits.
    limits: dict | None = None
    #: (F, T) which targets the tracker sees at each kept pose (``fixed``).
    fixed_visible: np.ndarray | None = None
    #: What the limits did, or None without limits: of the ``drawn`` random workspace poses, how many
    #: were ``unreachable`` or ``near_singular``, how many of the rest each stroke or joint limit
    #: dropped (``dropped_by_limit``, by its key in the config's ``limits``; a pose may break several),
    #: how many kept them all (``within_limits``) and became ``candidates``; with a calibrated model,
    #: how many more its commands dropped (``dropped_at_model``); the target readings the line of
    #: sight hides (``line_of_sight``: over the new candidates and at the planned poses) and the
    #: candidates left out for lying within ``min_spacing_deg`` of a planned or kept pose
    #: (``min_spacing``); each None where the config does not set that limit.
    limits_summary: dict | None = None

    @property
    def solver(self) -> str:
        return self.design.solver

    @property
    def status(self) -> str:
        return self.design.status

    @property
    def fallback(self) -> str | None:
        return self.design.fallback

    def sidecar(self) -> dict:
        """What POSES.json records: the criterion, the certificates, the solver and any fallback."""
        n = len(self.d_mm)
        seen = None if self.visible is None else [[t for t, v in zip(self.target_names, row) if v]
                                                  for row in self.visible]
        return {
            "schema": "psu_opt.plan/1", "criterion": self.criterion, "meaning": MEANING[self.criterion],
            "poses": n, "kept_poses": len(self.fixed_d_mm), "candidates": self.candidates,
            "designed_at": self.from_model or "the nominal machine", "base_parameters": list(self.base),
            "limits": self.limits or None,
            "targets_seen": seen,
            "kept_targets_seen": (None if self.visible is None or self.fixed_visible is None or not len(self.fixed_d_mm)
                                  else [[t for t, v in zip(self.target_names, row) if v] for row in self.fixed_visible]),
            "limits_summary": self.limits_summary,
            "approximate_design": {
                "certified_efficiency": self.design.efficiency, "target_efficiency": TARGET_EFFICIENCY,
                "solver": self.design.solver, "status": self.design.status, "fallback": self.design.fallback,
                "working_set": self.design.working_set, "rounds": self.design.rounds,
                "bound": {"criterion": self.criterion, "value": self.design.certificate.bound},
            },
            "planned_design": {"efficiency_at_least": self.efficiency,
                               "against": (f"any {n} poses added to the {len(self.fixed_d_mm)} kept ones"
                                           if len(self.fixed_d_mm) else f"any {n}-pose design"),
                               "criterion": self.value,
                               "cond_H": self.condition},
            "random_designs": {"count": len(self.random_values),
                               "criterion_median": float(np.median(self.random_values)),
                               "efficiency_at_least_median": (None if np.isnan(self.random_efficiency).any()
                                                              else float(np.median(self.random_efficiency))),
                               "cond_H_median": float(np.median(self.random_condition))},
        }


def _reachable_by(model, poses: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The candidates (K, k) a calibrated model can be commanded to, and its commands there; the
    others (the model's workspace edge differs from the nominal one) are dropped with a warning."""
    try:
        return poses, commands(model, poses, allow_outside_workspace=True)
    except UnreachablePose:
        keep, d = [], []
        for k in range(len(poses)):
            try:
                d.append(commands(model, poses[k:k + 1], allow_outside_workspace=True)[0])
                keep.append(k)
            except UnreachablePose:
                continue
    log.warning("%d of %d candidate poses cannot be reached by %s and were dropped", len(poses) - len(keep),
                len(poses), model.source)
    if len(keep) < n:
        raise InputError(f"{model.source}: only {len(keep)} of the candidate poses can be reached by this model; "
                         f"{n} poses were asked for")
    return poses[keep], np.array(d)


def _within_limits_by(config: Config, model, poses: np.ndarray, d_mm: np.ndarray,
                      n: int, tally: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The candidates whose commands at a calibrated ``model`` (``d_mm``) keep the set-up's limits:
    the candidates were drawn within them at the nominal commands, which differ from the model's
    (a leg's or slider's zero error moves its stroke). The others are dropped with a warning;
    ``tally`` receives how many break each limit."""
    checks = mechanism_of(config).limit_checks(config, nominal_kinematics(config).pose_frames(poses), d_mm)
    ok = np.ones(len(poses), dtype=bool)
    for key, keeps in checks.items():
        if tally is not None:
            tally[key] = int((~keeps).sum())
        ok &= keeps
    if ok.all():
        return poses, d_mm
    log.warning("%d of %d candidate poses break the limits at the commands of %s and were dropped",
                int((~ok).sum()), len(ok), model.source)
    if ok.sum() < n:
        raise InputError(f"{config.source}: limits: only {int(ok.sum())} of the candidate poses keep these limits at "
                         f"the commands of {model.source}; {n} poses were asked for")
    return poses[ok], d_mm[ok]


def _round_from_d(raw, rows, weights, free, fixed_idx, n, criterion, shortlist, conflicts, design):
    """Round an E or K design whose N largest weights leave the information singular (the exchanges,
    one pose at a time, cannot lift a rank by more than one pose's rows): start the exchanges from the
    D-optimal N poses instead, and record it with the design's fallbacks."""
    d_rows = criterion_rows(raw, "D")
    d_weights = np.zeros(len(rows))
    d_weights[free] = d_optimal(d_rows[free], TARGET_EFFICIENCY).weights
    start = round_design(d_rows, d_weights, n, "D", fixed=fixed_idx, conflicts=conflicts)
    chosen = round_design(rows, weights, n, criterion, shortlist=shortlist, fixed=fixed_idx, conflicts=conflicts,
                          start=start)
    note = (f"rounding: the {n} largest {criterion} weights left the information matrix singular; the exchanges "
            f"started from the D-optimal {n} poses")
    log.warning("the %s-optimal design: %s", criterion, note)
    return chosen, dataclasses.replace(design, fallback="; ".join(filter(None, [design.fallback, note])))


def workspace_candidates(config: Config, count: int, rng: np.random.Generator,
                         tally: dict | None = None) -> np.ndarray:
    """``count`` random workspace poses (internal units): reachable, well away from singularities, and within
    the set-up's stroke and joint limits (config.limits). ``tally``, where given, receives how many of
    the poses drawn each step dropped (:data:`Plan.limits_summary`'s first fields)."""
    kin = nominal_kinematics(config)
    ang = sample_poses(config, 4 * count, rng)
    frames = kin.pose_frames(ang)
    ok = kin.reachable_poses(frames)
    reachable = int(ok.sum())
    ok[ok] = kin.condition_number_poses(frames.subset(ok)) < 0.1 * kin.max_condition
    conditioned, dropped = int(ok.sum()), {}
    if config.limits.any():
        kept = frames.subset(ok)
        checks = mechanism_of(config).limit_checks(config, kept, kin.inverse_poses(kept))
        within = np.ones(len(kept), dtype=bool)
        for key, keeps in checks.items():
            dropped[key] = int((~keeps).sum())
            within &= keeps
        ok[ok] = within
    if tally is not None:
        tally.update(drawn=len(ang), unreachable=len(ang) - reachable, near_singular=reachable - conditioned,
                     dropped_by_limit=dropped, within_limits=int(ok.sum()), candidates=min(count, int(ok.sum())))
    ang = ang[ok][:count]
    if len(ang) < count:
        where = f"{config.source}: limits: " if config.limits.any() else "pose planning: "
        raise InputError(f"{where}only {len(ang)} of {4 * count} random workspace poses are reachable, "
                         f"well-conditioned" + (" and within these limits" if config.limits.any() else "")
                         + f"; {count} candidates were asked for")
    return ang


def _limits_summary(config: Config, tally: dict, visible: np.ndarray, free: np.ndarray, chosen: np.ndarray,
                    conflicts: np.ndarray | None, blind: int) -> dict | None:
    """:data:`Plan.limits_summary`: the candidates each limit dropped (``tally``, from
    :func:`workspace_candidates` and the model's commands), the target readings the line of sight hides
    among the new candidates and at the planned poses (``blind``: the candidates that saw no target,
    left out), and the candidates the spacing kept out of the plan; None without limits."""
    if not config.limits.any():
        return None
    out = dict(tally)
    out["line_of_sight"] = None if config.limits.acceptance_deg is None else {
        "candidate_readings": int(visible[free].size), "hidden_candidate_readings": int((~visible[free]).sum()),
        "candidates_without_sight": blind,  # left out of the candidates, before the counts above
        "planned_readings": int(visible[chosen].size), "hidden_planned_readings": int((~visible[chosen]).sum()),
        "planned_poses_with_hidden": int((~visible[chosen]).any(axis=1).sum())}
    if conflicts is None:
        out["min_spacing"] = None
    else:
        taken = np.zeros(len(conflicts), dtype=bool)
        taken[chosen] = True
        taken[: len(conflicts) - len(free)] = True  # the kept poses
        near = conflicts[:, taken].any(axis=1) & ~taken
        out["min_spacing"] = {"candidates_too_close": int(near[free].sum())}
    return out


def plan_poses(config: Config, n: int, criterion: str, rng: np.random.Generator, candidates: int = 300,
               names=None, random_trials: int = 20, progress=None, model=None,
               fixed: tuple[np.ndarray, np.ndarray] | None = None) -> Plan:
    """Choose ``n`` measurement poses from ``candidates`` random workspace poses.

    ``model``: design at a calibrated model's estimate (a second round); ``fixed``: (poses (F, k) in
    the mechanism's pose coordinates, internal units; actuator values (F, a) mm) of poses already
    measured, which stay and count, the ``n`` new ones added to them.
    ``progress(step)``, when given, is called as each of PLAN_STEPS is done (with a model, after
    MODEL_COMMANDS_STEP)."""
    done = progress or (lambda step: None)
    if criterion not in CRITERIA:
        raise OptionError(f"{{criterion}}: expected one of {', '.join(CRITERIA)}, got {criterion!r}", ("criterion",))
    if candidates < n:
        raise OptionError(f"{{candidates}}: {candidates} candidates cannot give {n} distinct poses", ("candidates",))
    tally: dict = {}
    new = workspace_candidates(config, candidates, rng, tally)
    mech = mechanism_of(config)
    f_ang, f_d = ((np.zeros((0, len(mech.pose_columns))), np.zeros((0, len(mech.actuator_columns))))
                  if fixed is None else fixed)
    kin = nominal_kinematics(config)
    if model is None:
        new_d = kin.inverse_poses(new)
    else:
        at_model: dict = {"unreachable": len(new)}
        new, new_d = _reachable_by(model, new, n)
        at_model["unreachable"] -= len(new)
        if config.limits.any():
            new, new_d = _within_limits_by(config, model, new, new_d, n, at_model)
        tally["dropped_at_model"] = at_model
        done(MODEL_COMMANDS_STEP)
    ang, d_all = np.concatenate([f_ang, new]), np.concatenate([f_d, new_d])
    frames = kin.pose_frames(ang)
    visible = mechanism_of(config).visible_targets(config, frames)
    if not visible.any():
        raise InputError(f"{config.source}: limits.line_of_sight: no target is in sight at any of the {len(ang)} "
                         f"candidate poses (the beam to the tracker, at the registration's translation, is more than "
                         f"{config.limits.acceptance_deg:g} deg from every nest's normal); check the normals' "
                         f"direction (platform axes, pointing out of the nest) and acceptance_deg")
    # A new candidate that sees no target adds no reading: it is no candidate (planned, it would
    # be a pose measured for nothing).
    blind = ~visible[len(f_ang):].any(axis=1)
    if blind.any():
        sighted = int((~blind).sum())
        if sighted < n:
            raise OptionError(f"{{poses}}: only {sighted} of the {len(blind)} candidate poses see a target "
                              f"(limits.line_of_sight); plan at most {sighted} poses, or draw more {{candidates}}",
                              ("poses", "candidates"))
        keep = np.concatenate([np.ones(len(f_ang), dtype=bool), ~blind])
        ang, d_all, visible = ang[keep], d_all[keep], visible[keep]
        frames = kin.pose_frames(ang)
    raw, base, d = candidate_rows(config, ang, names, model=model, d_mm=d_all, visible=visible)
    nf = len(f_ang)
    fixed_idx, free = np.arange(nf), np.arange(nf, len(ang))
    m = raw.shape[1]
    if (n + nf) * m <= len(base):
        raise SingularDesign(f"{{poses}}: {n + nf} poses give {(n + nf) * m} readings for {len(base)} identifiable "
                             f"parameters; plan at least {len(base) // m + 1 - nf} poses", needed=len(base),
                             options=("poses",))
    rows = criterion_rows(raw, criterion)
    done(PLAN_STEPS[0])
    design = approximate_design(rows[free], criterion, whitened_k=mech.k_design_whitened)
    done(PLAN_STEPS[1])
    weights = np.concatenate([np.zeros(nf), design.weights])
    conflicts = spacing_conflicts(frames.R, config.limits.min_spacing_deg)
    shortlist = max(3 * n, 3 * len(base))
    chosen = round_design(rows, weights, n, criterion, shortlist=shortlist, fixed=fixed_idx, conflicts=conflicts)
    K = len(rows)
    pick = lambda sel: np.isin(np.arange(K), np.concatenate([fixed_idx, sel])) / (len(sel) + nf)  # noqa: E731
    M = information(rows, pick(chosen))
    if criterion in ("E", "K") and not np.isfinite(criterion_value(M, criterion)):
        chosen, design = _round_from_d(raw, rows, weights, free, fixed_idx, n, criterion, shortlist, conflicts,
                                       design)
        M = information(rows, pick(chosen))
    done(PLAN_STEPS[2])
    if not np.isfinite(criterion_value(M, criterion)):
        raise SingularDesign(f"{{poses}}: no {n} of the candidate poses determine the {len(base)} identifiable "
                             f"parameters (singular information matrix); plan more poses",
                             rank=int(np.linalg.matrix_rank(M)), needed=len(base), options=("poses",))
    summary = _limits_summary(config, tally, visible, free, chosen, conflicts, int(blind.sum()))
    rand = [rng.choice(free, n, replace=False) for _ in range(random_trials)]

    def cond(sel):  # of the tolerance-scaled H of the chosen poses (and the kept ones)
        return float(np.sqrt(np.linalg.cond(information(raw, pick(sel)))))

    def efficiency(sel):
        if nf:
            return augmentation_efficiency(rows, fixed_idx, sel, free, criterion)
        return design.certificate.efficiency(information(rows, pick(sel)))

    rand_M = [information(rows, pick(s)) for s in rand]
    plan = Plan(poses=ang[chosen], d_mm=d[chosen], criterion=criterion, value=criterion_value(M, criterion),
                random_values=np.array([criterion_value(Mr, criterion) for Mr in rand_M]), condition=cond(chosen),
                random_condition=np.array([cond(s) for s in rand]), base=base, design=design,
                efficiency=efficiency(chosen), candidates=candidates,
                random_efficiency=np.array([np.nan if efficiency(s) is None else efficiency(s) for s in rand]),
                fixed_poses=f_ang, fixed_d_mm=f_d, visible=visible[chosen],
                target_names=config.tracker.target_names, from_model=None if model is None else model.source,
                limits=mechanism_of(config).limits_to_dict(config) if config.limits.any() else None,
                fixed_visible=visible[fixed_idx], limits_summary=summary)
    done(PLAN_STEPS[3])
    return plan
