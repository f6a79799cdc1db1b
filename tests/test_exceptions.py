"""Typed exceptions: bad input is InputError; a numerical failure is a NumericalFailure subtype that
carries its data, and only that is caught where code steers on a failure (planner retry, the
planning study's N search and its table, the sweep's failed trials), so a bug is not swallowed."""

import re
from types import SimpleNamespace

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.config import load_config
from psu_opt.exceptions import (ChainNotClosed, InputError, NoConvergence, NumericalFailure, SingularDesign,
                                UnreachablePose)
from psu_opt.manipulator import ManipulatorModel
from tests.conftest import PAPER_CONFIG


@pytest.fixture(scope="module")
def cfg():
    return load_config(PAPER_CONFIG)


def test_the_two_families_do_not_mix():
    for t in (UnreachablePose, ChainNotClosed, SingularDesign, NoConvergence):
        assert issubclass(t, NumericalFailure) and not issubclass(t, InputError)
    assert not issubclass(InputError, NumericalFailure)
    e = SingularDesign("no 3 of the   candidate poses\n determine them", rank=5, needed=9)
    assert str(e) == "no 3 of the candidate poses determine them" and (e.rank, e.needed) == (5, 9)
    p = e.with_prefix("study.yaml: options.parts: plan.yaml: ")
    assert type(p) is SingularDesign and (p.rank, p.needed) == (5, 9)
    assert str(p) == "study.yaml: options.parts: plan.yaml: no 3 of the candidate poses determine them"
    assert str(e) == "no 3 of the candidate poses determine them"
    assert NoConvergence("x", status="infeasible").status == "infeasible"


def test_an_unreachable_target_through_compensate_carries_its_pose(cfg):
    from psu_opt.compensation import commands

    model = ManipulatorModel(cfg, (), source="nominal")
    ang = np.radians([[10, 10, -30], [45, 20, 120]])
    with pytest.raises(UnreachablePose, match=r"target 2 \(psi=45\.0000, theta=20\.0000, phi=120\.0000 deg\) is "
                                              "unreachable") as err:
        commands(model, ang, ["target 1", "target 2"], allow_outside_workspace=True)
    assert (err.value.pose, err.value.index) == ("target 2", 1)
    assert np.allclose(np.degrees(err.value.values), [45, 20, 120])
    # The workspace guard is the user's limit: bad input, as before.
    with pytest.raises(InputError, match="outside the configured workspace"):
        commands(model, ang, ["target 1", "target 2"])


def test_a_design_with_too_few_poses_is_singular_and_says_what_it_needs(cfg):
    from psu_opt.design import plan_poses

    from psu_opt.cli._common import user_message

    with pytest.raises(SingularDesign, match=r"^poses: 2 poses give \d+ readings for \d+ identifiable") as err:
        plan_poses(cfg, 2, "D", np.random.default_rng(0), candidates=40, random_trials=1)
    assert err.value.needed > 6 and err.value.rank is None
    # The library names its argument; the CLI's line names the flag.
    assert err.value.options == ("poses",)
    assert re.match(r"--poses: 2 poses give \d+ readings for \d+ identifiable", user_message(err.value))


def test_the_cli_prints_a_numerical_failure_as_one_line_with_status_2(tmp_path, capsys):
    joints = tmp_path / "j.csv"
    joints.write_text("d1_mm,d2_mm,d3_mm\n380,380,380\n100,900,400\n")
    out = tmp_path / "p.csv"
    assert main(["predict", str(PAPER_CONFIG), str(joints), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("psu-opt: error: ") and "forward position did not converge" in err
    assert not out.exists()


@pytest.mark.parametrize("bug", [InputError("a bug that says input"), ValueError("a plain bug")])
def test_the_planner_retry_does_not_swallow_a_bug(monkeypatch, bug):
    import psu_opt.design.planner as planner

    def commands(model, ang, allow_outside_workspace=False):
        raise bug

    monkeypatch.setattr(planner, "commands", commands)
    with pytest.raises(type(bug), match="bug"):
        planner._reachable_by(SimpleNamespace(source="m.yaml"), np.zeros((4, 3)), 2)


def _judge(angles, seed):
    """A stand-in score of a random design (the test is about the criteria's failures)."""
    from psu_opt.experiments.planning import FIGURES

    return SimpleNamespace(**{f: 1.0 for f in FIGURES}, converged=True, rank=1, to_dict=lambda: {})


@pytest.mark.parametrize("bug", [InputError("a bug that says input"), ValueError("a plain bug")])
def test_the_planning_study_does_not_swallow_a_bug(monkeypatch, cfg, bug):
    import psu_opt.experiments.planning as planning

    calls = []

    def plan_poses(*args, **kwargs):
        calls.append(args[1])
        raise bug

    monkeypatch.setattr(planning, "plan_poses", plan_poses)
    with pytest.raises(type(bug), match="bug"):  # the N search
        planning.full_rank(cfg, 40)
    assert len(calls) == 1
    ctx = SimpleNamespace(options=planning.PlanningOptions(random_designs=1, grid=False, criteria=("D",),
                                                           candidates=40))
    with pytest.raises(type(bug), match="bug"):  # the table of designs at one N
        planning._designs_at(ctx, cfg, _judge, 12, np.random.default_rng(0), lambda: None)


def test_the_planning_study_records_and_searches_past_singular_designs(monkeypatch, cfg):
    import psu_opt.experiments.planning as planning

    calls = []

    def plan_poses(*args, **kwargs):
        calls.append(args[1])
        if len(calls) < 3:
            raise SingularDesign(f"--poses: no {args[1]} of the candidate poses determine them", rank=1, needed=2)
        return None

    monkeypatch.setattr(planning, "plan_poses", plan_poses)
    r, n = planning.full_rank(cfg, 40)
    assert n == calls[2] == calls[0] + 2
    calls.clear()
    ctx = SimpleNamespace(options=planning.PlanningOptions(random_designs=1, grid=False, criteria=("D",),
                                                           candidates=40))
    out = planning._designs_at(ctx, cfg, _judge, 12, np.random.default_rng(0), lambda: None)
    assert out["D"] == {"failed": "--poses: no 12 of the candidate poses determine them"}


def test_a_sweep_trial_records_numerical_failures_and_raises_bugs(monkeypatch, cfg):
    import psu_opt.experiments.linear_nonlinear as ln

    def failing(exc):
        def identify(*args, **kwargs):
            raise exc
        return identify

    monkeypatch.setattr(ln, "identify", failing(NoConvergence("the solve stalled", status="stalled")))
    rec = ln._method_record(cfg, None, "linear", {}, None, None)
    assert rec["status"] == "failed" and rec["detail"] == "identification: the solve stalled"
    monkeypatch.setattr(ln, "identify", failing(ChainNotClosed("pose 3: the exact chain did not close")))
    assert ln._method_record(cfg, None, "map", {}, None, None)["status"] == "failed"
    for bug in (InputError("a bug that says input"), ValueError("a plain bug")):
        monkeypatch.setattr(ln, "identify", failing(bug))
        with pytest.raises(type(bug), match="bug"):
            ln._method_record(cfg, None, "linear", {}, None, None)


# ---- only the edge writes flag names -------------------------------------------------------------


def test_an_option_error_names_the_option_by_its_library_name_and_the_cli_by_its_flag():
    import pickle

    from psu_opt.cli._common import user_message
    from psu_opt.exceptions import flag
    from psu_opt.exceptions import OptionError

    exc = OptionError("{allow_outside_workspace}: no; {workers} and {scheduler}", ("allow_outside_workspace", "workers",
                                                                                 "scheduler"))
    assert isinstance(exc, InputError)
    assert str(exc) == "allow_outside_workspace: no; workers and scheduler"
    assert user_message(exc) == "--allow-outside-workspace: no; --workers and --scheduler"
    assert flag("allow_outside_workspace") == "--allow-outside-workspace"
    back = pickle.loads(pickle.dumps(exc))  # as from a worker process
    assert type(back) is OptionError and user_message(back) == user_message(exc)
    assert user_message(InputError("a: b")) == "a: b"
    prefixed = SingularDesign("{poses}: too few", options=("poses",)).with_prefix("study.yaml: ")
    assert str(prefixed) == "study.yaml: poses: too few" and user_message(prefixed) == "study.yaml: --poses: too few"


def test_the_planner_and_the_engine_name_no_flag(cfg):
    from psu_opt.cli._common import user_message
    from psu_opt.design import plan_poses
    from psu_opt.experiments.sweep import Engine, scheduler_address

    with pytest.raises(InputError) as err:
        plan_poses(cfg, 10, "X", np.random.default_rng(0), candidates=40)
    assert str(err.value).startswith("criterion: expected one of D, A, E, K, got 'X'")
    assert user_message(err.value).startswith("--criterion: expected one of D, A, E, K")
    with pytest.raises(InputError) as err:
        plan_poses(cfg, 10, "D", np.random.default_rng(0), candidates=5)
    assert user_message(err.value) == "--candidates: 5 candidates cannot give 10 distinct poses"
    with pytest.raises(InputError) as err:
        Engine(workers=0)
    assert "--" not in str(err.value) and user_message(err.value) == "--workers: expected a positive integer, got 0"
    with pytest.raises(InputError) as err:
        Engine(workers=2, scheduler="tcp://h:1")
    assert user_message(err.value) == "--workers and --scheduler: give one of them"
    with pytest.raises(InputError) as err:
        scheduler_address("ucx://h:1")
    assert str(err.value).startswith("scheduler: ") and user_message(err.value).startswith("--scheduler: 'ucx://h:1'")


def test_the_workspace_guard_names_its_argument_and_the_cli_its_flag(tmp_path, capsys):
    from psu_opt.compensation import commands

    model = ManipulatorModel.nominal(load_config(PAPER_CONFIG))
    with pytest.raises(InputError, match=r"is outside the configured workspace .*; allow_outside_workspace lifts this"):
        commands(model, np.radians([[30.0, 21.0, 0.0]]), ["target 1"])
    t = tmp_path / "t.csv"
    t.write_text("psi_deg,theta_deg,phi_deg\n30,21,0\n")
    assert main(["compensate", str(PAPER_CONFIG), str(t), "--out", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.rstrip().endswith("deg); --allow-outside-workspace lifts this"), err


def test_an_output_directory_refusal_names_the_options_only_at_the_edge(tmp_path):
    from psu_opt.cli._common import user_message
    from psu_opt.io import check_output_directory

    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "mine.txt").write_text("x")
    with pytest.raises(InputError) as err:
        check_output_directory(tmp_path / "d")
    assert str(err.value).endswith("psu-opt did not write; give force to replace it, or another out")
    assert user_message(err.value).endswith("psu-opt did not write; give --force to replace it, or another --out")
    with pytest.raises(InputError) as err:
        check_output_directory(tmp_path / "d", force_hint="give another {report} directory")
    assert user_message(err.value).endswith("; give another --report directory")


def test_the_export_record_carries_its_sample_size():
    from psu_opt.export import build_export
    from psu_opt.mechanisms.psu_s.export import CHECK_POSES

    export = build_export(ManipulatorModel.nominal(load_config(PAPER_CONFIG)))
    assert export.sample_poses == CHECK_POSES
    assert f"over {CHECK_POSES} seeded" in export.document["max_deviation_sample"]
    assert export.schema == "psu_opt.export/1" and export.max_deviation_deg == export.document["max_deviation_deg"]
    assert export.text("json").startswith("{")


def test_library_sentences_name_options_and_the_cli_spells_them_as_flags(tmp_path, capsys):
    """Item 5: the library's messages name an option by its library name; only the CLI writes the flag."""
    from psu_opt.catalog import check_simulated
    from psu_opt.cli._common import user_message
    from psu_opt.measurement import simulate

    with pytest.raises(InputError) as exc:
        check_simulated({"reg_x": 0.5}, "orientation", "errors.yaml: errors")
    assert "--" not in str(exc.value) and "so kind orientation cannot show it" in str(exc.value)
    assert "so --kind orientation cannot show it; simulate --kind points or mixed" in user_message(exc.value)
    with pytest.raises(InputError) as exc:
        check_simulated({"frame_a": 0.01}, "points", "errors.yaml: errors")
    assert "--kind points does not give; simulate --kind orientation" in user_message(exc.value)
    with pytest.raises(InputError) as exc:
        simulate(load_config(PAPER_CONFIG), np.zeros((1, 3)), np.zeros(3), np.random.default_rng(0), kind="angles")
    assert str(exc.value) == "kind: expected one of points, orientation, mixed, got 'angles'"
    assert user_message(exc.value).startswith("--kind: expected one of points, orientation, mixed")
    from psu_opt.exceptions import ChainNotClosed

    failure = ChainNotClosed("p: too far for a linearised identification, use {method} iterated or nonlinear",
                             "p", 0, options=("method",))
    assert str(failure).endswith("use method iterated or nonlinear")
    assert user_message(failure).endswith("use --method iterated or nonlinear")
