"""The sweep engine: the same records on every backend, resume after a kill, and the
linear-versus-nonlinear ordering it exists to measure."""

import dataclasses
import hashlib
import json
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import load_config
from psu_opt.mechanisms import build_catalog
from psu_opt.experiments.calibration import workspace_angles
from psu_opt.experiments.linear_nonlinear import Spec, trial
from psu_opt.experiments.sweep import Engine, read_stream, run_trials, trial_seed
from tests.conftest import PAPER_CONFIG, ROOT


def _spec(methods=("linear", "nonlinear")):
    cfg = load_config(PAPER_CONFIG)
    cfg = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, parameters="paper-26"),
                              tracker=dataclasses.replace(cfg.tracker, registration_estimate="fixed"))
    drawn = tuple(build_catalog(cfg).subset("paper-26"))
    return Spec(cfg, drawn, tuple(methods), workspace_angles(cfg, 30, np.random.default_rng(0)))


def _trials(spec, scales=(0.5, 5.0), reps=2):
    out = []
    for s in scales:
        for rep in range(reps):
            key = (("error_scale", s), ("home_offset_mm", 0.0), ("noise_mm", 0.015), ("poses", 30), ("rep", rep))
            out.append((key, (spec, key, trial_seed(7, key))))
    return out


def _without_times(records):
    """Records with the solve times removed (they differ run to run)."""
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k != "seconds"}
        return x
    return {k: strip(v) for k, v in records.items()}


def test_trial_seeds_depend_on_the_coordinates_only():
    a = (("error_scale", 1.0), ("rep", 0))
    assert trial_seed(3, a) == trial_seed(3, tuple(a)) and trial_seed(3, a) != trial_seed(4, a)
    assert trial_seed(3, a) != trial_seed(3, (("error_scale", 1.0), ("rep", 1)))
    assert 0 <= trial_seed(3, a) < 2 ** 63


def test_the_same_records_with_one_worker_two_workers_and_a_dask_cluster():
    distributed = pytest.importorskip("distributed")
    spec = _spec()
    trials = _trials(spec)
    one = run_trials(Engine(progress=False), trial, trials)
    two = run_trials(Engine(workers=2, progress=False), trial, list(reversed(trials)))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            dask = run_trials(Engine(scheduler=client, progress=False), trial, trials)
    assert sorted(one) == sorted(two) == sorted(dask) and len(one) == len(trials)
    assert _without_times(one) == _without_times(two) == _without_times(dask)
    assert all(r["status"] == "ok" for r in one.values())


_CALLS = []


def _counted(payload):
    _CALLS.append(payload)
    if payload == "boom":
        raise KeyboardInterrupt  # the run is stopped here
    return {"value": payload * 2}


def test_a_stopped_sweep_resumes_without_redoing_finished_trials(tmp_path):
    stream = tmp_path / "trials.jsonl"
    items = [((("k", i),), i) for i in range(6)]
    stopped = items[:3] + [((("k", 99),), "boom")] + items[3:]
    with pytest.raises(KeyboardInterrupt):
        run_trials(Engine(stream=stream, progress=False), _counted, stopped)
    assert len(read_stream(stream)) == 3
    # A kill mid-write leaves a torn last line; it is ignored.
    with open(stream, "a") as f:
        f.write('{"key": [["k", 4]], "rec')
    _CALLS.clear()
    resumed = run_trials(Engine(stream=stream, progress=False), _counted, items)
    assert _CALLS == [3, 4, 5]
    assert resumed == run_trials(Engine(progress=False), _counted, items)
    # The torn line was cut, not glued to the next record: every finished trial is in the stream.
    assert len(read_stream(stream)) == 6


def _costed(payload):
    _CALLS.append(payload)
    return {"value": payload * 2}


_costed.cost = lambda payload: payload % 3  # an estimate of the trial's run time


def test_trials_with_a_cost_go_out_longest_first_and_come_back_in_the_given_order(tmp_path):
    items = [((("k", i),), i) for i in range(7)]
    _CALLS.clear()
    records = run_trials(Engine(progress=False), _costed, items)
    assert _CALLS == [2, 5, 1, 4, 0, 3, 6]  # by decreasing cost, ties in the given order
    assert list(records) == [json.dumps([["k", i]]) for i in range(7)]
    assert records == run_trials(Engine(progress=False), _counted, items)
    # A resumed run hands out what is left in the same order.
    stream = tmp_path / "trials.jsonl"
    run_trials(Engine(stream=stream, progress=False), _costed, items[:3])
    _CALLS.clear()
    assert run_trials(Engine(stream=stream, progress=False), _costed, items) == records
    assert _CALLS == [5, 4, 3, 6]


def test_trials_with_a_cost_start_longest_first_on_a_dask_worker_too():
    distributed = pytest.importorskip("distributed")
    items = [((("k", i),), i) for i in range(7)]
    _CALLS.clear()
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            records = run_trials(Engine(scheduler=client, progress=False), _costed, items)
    assert _CALLS == [2, 5, 1, 4, 0, 3, 6]  # the in-process order: Dask keeps it
    assert records == run_trials(Engine(progress=False), _counted, items)


def test_the_documented_dask_worker_config_is_the_engines_and_does_what_it_says():
    pytest.importorskip("distributed")
    import dask
    from distributed.nanny import _get_env_variables

    from psu_opt.experiments.sweep import DASK_WORKER_CONFIG

    text = (ROOT / "docs" / "interfaces.md").read_text()
    block = text.split("Dask workers (`run --scheduler`)")[1].split("```yaml\n")[1].split("```")[0]

    def flat(d, prefix=""):
        return {k: v for key, val in d.items()
                for k, v in (flat(val, f"{prefix}{key}.").items() if isinstance(val, dict) else [(prefix + key, val)])}

    assert flat(yaml.safe_load(block)) == DASK_WORKER_CONFIG
    with dask.config.set(DASK_WORKER_CONFIG):
        assert dask.config.get("distributed.worker.profile.enabled") is False
        env = _get_env_variables("distributed.nanny.pre-spawn-environ")
        assert "MALLOC_TRIM_THRESHOLD_" not in env and env.get("OMP_NUM_THREADS") == "1"


def test_a_killed_run_resumes_to_the_records_of_an_uninterrupted_one(tmp_path):
    exp = tmp_path / "lvn.yaml"
    exp.write_text(yaml.safe_dump({
        "kind": "linear_vs_nonlinear", "config": str(PAPER_CONFIG), "seed": 2,
        "options": {"error_scale": [0.5, 5.0], "home_offset_mm": [0.0], "noise_mm": [0.015], "poses": [30],
                    "repetitions": 2, "methods": ["linear", "iterated"], "validation_poses": 30,
                    "headline_poses": 30}}))
    out = tmp_path / "out"
    trials_dir = tmp_path / ".out.psu_opt_trials"
    cmd = [sys.executable, "-m", "psu_opt", "run", str(exp), "--out", str(out), "-q"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:
        files = list(trials_dir.glob("*.jsonl")) if trials_dir.exists() else []
        if files and len(read_stream(files[0])) >= 1:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    finished = read_stream(files[0])
    assert 1 <= len(finished) < 4, len(finished)
    # The resumed and the uninterrupted runs in this process: only the killed one needs its own.
    assert main(cmd[3:]) == 0
    assert not trials_dir.exists()  # removed once the output is written
    resumed = {json.dumps(t["key"], sort_keys=True): t for t in json.loads((out / "results.json").read_text())["trials"]}
    for key, rec in finished.items():  # the finished trials were kept, not redone: same times too
        assert resumed[key]["methods"] == rec["methods"]
    whole = tmp_path / "whole"
    assert main(cmd[3:-3] + ["--out", str(whole), "-q"]) == 0
    again = {json.dumps(t["key"], sort_keys=True): t for t in json.loads((whole / "results.json").read_text())["trials"]}
    assert _without_times(resumed) == _without_times(again)


def test_nonlinear_beats_one_shot_linear_at_mm_errors_and_they_agree_at_small_ones():
    spec = dataclasses.replace(_spec(("linear", "nonlinear")))
    spec = dataclasses.replace(spec, config=dataclasses.replace(spec.config))
    big = trial((spec, (("error_scale", 1.0), ("home_offset_mm", 3.0), ("noise_mm", 0.002), ("poses", 54)), 11))
    small = trial((spec, (("error_scale", 0.1), ("home_offset_mm", 0.0), ("noise_mm", 0.002), ("poses", 54)), 12))
    b, s = big["methods"], small["methods"]
    factor = b["linear"]["held_out_max_deg"] / b["nonlinear"]["held_out_max_deg"]
    print(f"mm-scale errors, 0.002 mm noise: linear {b['linear']['held_out_max_deg']:.3g} deg, nonlinear "
          f"{b['nonlinear']['held_out_max_deg']:.3g} deg: nonlinear better by {factor:.3g}x; at 0.1x tolerance: "
          f"{s['linear']['held_out_max_deg']:.3g} against {s['nonlinear']['held_out_max_deg']:.3g} deg")
    assert factor > 5
    assert b["nonlinear"]["param_error_sigma_rms"] < 3
    # At small errors the two agree within the noise: each within 2x of the other, both at the floor the
    # nonlinear fit reaches at mm-scale errors (the noise's own share).
    ratio = s["linear"]["held_out_max_deg"] / s["nonlinear"]["held_out_max_deg"]
    assert 0.5 < ratio < 2
    assert max(s["linear"]["held_out_max_deg"], s["nonlinear"]["held_out_max_deg"]) < 2 * b["nonlinear"]["held_out_max_deg"]
    assert s["linear"]["param_error_sigma_rms"] < 3 and s["nonlinear"]["param_error_sigma_rms"] < 3


def test_run_takes_workers_or_a_scheduler_and_refuses_a_bad_one(tmp_path, capsys):
    from psu_opt.cli import main

    exp = tmp_path / "lvn.yaml"
    exp.write_text(yaml.safe_dump({
        "kind": "linear_vs_nonlinear", "config": str(PAPER_CONFIG),
        "options": {"error_scale": [1.0], "home_offset_mm": [0.0], "noise_mm": [0.015], "poses": [30],
                    "repetitions": 2, "methods": ["linear", "iterated"], "validation_poses": 20,
                    "headline_poses": 30}}))
    assert main(["run", str(exp), "--out", str(tmp_path / "a"), "--workers", "2", "-q"]) == 0
    assert main(["run", str(exp), "--out", str(tmp_path / "b"), "-q"]) == 0
    a, b = (json.loads((tmp_path / d / "results.json").read_text())["trials"] for d in "ab")
    assert _without_times({json.dumps(t["key"]): t for t in a}) == _without_times({json.dumps(t["key"]): t for t in b})
    capsys.readouterr()
    for address in ("bogus://nowhere", "ucx://127.0.0.1:8786", "tls://127.0.0.1:8786", "inproc://x/1/2",
                    "tcp://127.0.0.1:99999", "tcp://no port", ""):
        assert main(["run", str(exp), "--out", str(tmp_path / "c"), "--scheduler", address, "-q"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--scheduler: " in err and ("tcp:// only" in err or "expected" in err), err
    with socket.socket() as s:  # a port where nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["run", str(exp), "--out", str(tmp_path / "c"), "--scheduler", f"127.0.0.1:{port}", "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "lvn.yaml"]  # refused before any work
    assert main(["run", str(exp), "--out", str(tmp_path / "d"), "--workers", "0", "-q"]) == 2
    assert "--workers: expected a positive integer" in capsys.readouterr().err


def test_an_edited_config_or_experiment_never_reuses_the_old_trials(tmp_path):
    from psu_opt.experiments.runner import trials_stream

    cfg = load_config(PAPER_CONFIG)
    resolved = {"kind": "linear_vs_nonlinear", "config": str(PAPER_CONFIG), "seed": 0, "options": {"repetitions": 2}}
    same = trials_stream(tmp_path, resolved, cfg)
    assert same == trials_stream(tmp_path, dict(resolved), cfg)
    edited = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, noise_std_mm=0.02))
    assert trials_stream(tmp_path, resolved, edited) != same
    assert trials_stream(tmp_path, {**resolved, "seed": 1}, cfg) != same


def _stream_lines(stream):
    return stream.read_bytes().split(b"\n")[:-1]


@pytest.mark.parametrize("attack,reason", [
    (lambda line: b"\xff\xfe\x00 not utf-8 " + line[:20], "are not readable JSON records"),
    (lambda line: line.replace(b'"value": 4', b'"value": 5'), "fail their checksum"),
    (lambda line: line.replace(b'[["k", 2]]', b'[["k", 3]]'), "fail their checksum"),  # moved to another key
    (lambda line: json.dumps({k: v for k, v in json.loads(line).items() if k != "sha256"}).encode(),
     "carry no checksum"),
    (lambda line: json.dumps({**json.loads(line), "record": [1]}).encode(), "are not of the shape"),
    (lambda line: json.dumps({**json.loads(line), "sha256": None}).encode(), "are not of the shape"),
    (lambda line: b"[" * 100000, "are not readable JSON records"),
])
def test_a_damaged_edited_or_unverified_stream_record_is_redone_with_a_warning(tmp_path, caplog, attack, reason):
    stream = tmp_path / "trials.jsonl"
    items = [((("k", i),), i) for i in range(4)]
    clean = run_trials(Engine(stream=stream, progress=False), _counted, items)
    lines = _stream_lines(stream)
    lines[2] = attack(lines[2])
    stream.write_bytes(b"\n".join(lines) + b"\n")
    _CALLS.clear()
    caplog.clear()
    assert run_trials(Engine(stream=stream, progress=False), _counted, items) == clean
    assert _CALLS == [2] and f"1 line(s) {reason}" in caplog.text and "redone" in caplog.text
    # The bad line was dropped from the stream: the next resume is clean and redoes nothing.
    _CALLS.clear()
    caplog.clear()
    assert run_trials(Engine(stream=stream, progress=False), _counted, items) == clean
    assert _CALLS == [] and caplog.text == "" and len(read_stream(stream)) == 4


def test_every_stream_record_carries_a_checksum_of_itself_and_its_key(tmp_path):
    stream = tmp_path / "trials.jsonl"
    run_trials(Engine(stream=stream, progress=False), _counted, [((("k", 1), ("name", "x")), 1)])
    (item,) = [json.loads(line) for line in _stream_lines(stream)]
    assert set(item) == {"key", "record", "sha256"}
    text = json.dumps([item["key"], item["record"]], sort_keys=True, separators=(",", ":"))
    assert item["sha256"] == hashlib.sha256(text.encode()).hexdigest()


def test_a_stream_that_cannot_be_read_or_written_is_one_line(tmp_path):
    from psu_opt.exceptions import InputError

    items = [((("k", 1),), 1)]
    (tmp_path / "folder.jsonl").mkdir()
    with pytest.raises(InputError, match="folder.jsonl: cannot read the trials stream"):
        run_trials(Engine(stream=tmp_path / "folder.jsonl", progress=False), _counted, items)
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="trials.jsonl: cannot (read|write) the trials stream"):
        run_trials(Engine(stream=tmp_path / "file" / "trials.jsonl", progress=False), _counted, items)
