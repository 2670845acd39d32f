"""Nothing lost, every bad input named: the CLI's and the API's refusals, atomic saves, resumes that load only
matching complete runs, and Ctrl-C that keeps the last iterate."""

import json
import os
import re
import signal
from pathlib import Path

import numpy as np
import pytest

import problems
from rs_ocp import result as result_module
import rs_ocp
from rs_ocp import Result, ResultFileError, Smoothing, solve
from rs_ocp.cli import main
from rs_ocp.runs import Run, execute_runs

# (argv, what the message must name): each refused with exit code 2, no traceback, before any folder is written
BAD_CLI = [
    (["solve", "pendulum-friction", "--param", "mass=nan"], "mass"),
    (["solve", "pendulum-friction", "--param", "mass=abc"], "mass"),
    (["solve", "pendulum-friction", "--param", "length=nan"], "length"),
    (["solve", "pendulum-friction", "--param", "friction=nan"], "friction"),
    (["solve", "pendulum-friction", "--param", "mass=None"], "mass"),
    (["solve", "pendulum-friction", "--max-samples", "2"], "--max-samples"),
    (["solve", "pendulum-friction", "--method", "ipopt", "--max-samples", "8"], "--max-samples"),
    (["solve", "pendulum-friction", "--max-samples", "many"], "--max-samples"),
    (["solve", "pendulum-friction", "--smoothing", "none", "--max-samples", "8"], "--max-samples"),
    (["solve", "pendulum-friction", "--smoothing", "none", "--samples", "8"], "--samples"),
    (["compare", "pendulum-friction", "--seeds", "10000000000"], "--seeds"),
    (["benchmark", str(Path(__file__).resolve().parents[1] / "examples" / "friction_systems.py") + ":pendulum"],
     "do not run on the compiled core"),
    (["compare", "pendulum-friction", "--seeds", "0-10000000000"], "--seeds"),
    (["solve", "pendulum-friction", "--init", ""], "--init"),
    (["compare", "pendulum-friction", "--scheduler", ""], "--scheduler"),
    (["solve", "pendulum-friction", "--smoothing", "none", "--estimator", "zero-order"], "--estimator"),
    (["solve", "pendulum-friction", "--param", "mass=1e999"], "mass"),
    (["solve", "pendulum-friction", "--param", "length=1e999"], "length"),
    (["solve", "pendulum-friction", "--param", "friction=1e999"], "friction"),
    (["solve", "pendulum-friction", "--param", "friction=0"], "friction"),
    (["solve", "pendulum", "--param", "masss=2"], "masss"),
    (["solve", "pendulum", "--param", "horizon=2.5"], "horizon"),
    (["solve", "pendulum", "--param", "w_u=-1"], "w_u"),
    (["solve", "cube-lift", "--param", "mu=-0.1"], "mu"),
    (["solve", "double-pendulum-friction", "--param", "masses=(1.0,)"], "masses"),
    (["solve", "pendulum", "--seed", "-1"], "seed"),
    (["solve", "pendulum", "--seed", "x"], "--seed"),
    (["solve", "pendulum", "--max-iter", "0"], "max_iter"),
    (["solve", "pendulum", "--samples", "-3"], "samples"),
    (["solve", "pendulum", "--smoothing", "sometimes"], "--smoothing"),
    (["solve", "pendulum", "--estimator", "third-order"], "--estimator"),
    (["compare", "pendulum-friction", "--seeds", "0"], "--seeds"),
    (["compare", "pendulum-friction", "--seeds", "-1"], "--seeds"),
    (["compare", "pendulum-friction", "--methods", ","], "--methods"),
    (["compare", "pendulum-friction", "--variants", ","], "--variants"),
    (["compare", "pendulum-friction", "--methods", "sqp"], "--methods"),
    (["compare", "pendulum", "--param", "mass=nan"], "mass"),
    (["study", "schedule", "--seeds", "0"], "--seeds"),
    (["study", "samples", "--seeds", "-1"], "--seeds"),
    (["study", "samples", "--samples", "1,-2"], "--samples"),
    (["benchmark", "pendulum", "--samples", "abc"], "--samples"),
    (["benchmark", "pendulum", "--iterations", "-1"], "--iterations"),
    (["benchmark", "pendulum", "--rounds", "0"], "--rounds"),
    (["benchmark", "pendulum", "--rounds", "many"], "--rounds"),
    (["benchmark", "pendulum", "--param", "dt=0"], "dt"),
    (["benchmark", "pendulum", "--contact"], "--contact"),
    (["benchmark", "pendulum", "--threads", "1"], "--threads"),
    (["solve", "pendulum", "--threads", "0"], "--threads"),
    (["solve", "pendulum", "--max-iter", "x"], "--max-iter"),
    (["solve", "pendulum", "--samples", "x"], "--samples"),
    (["solve", "pendulum", "--method", "ddp", "--estimator", "7"], "--estimator"),
    (["compare", "pendulum", "--seeds", "x"], "--seeds"),
    (["compare", "pendulum", "--samples", "0"], "samples"),
    (["compare", "pendulum", "--variants", "sometimes"], "--variants"),
    (["study", "samples", "--problem", "cube-fly"], "cube-fly"),
    (["study", "samples", "--seeds", "x"], "--seeds"),
    (["study", "schedule", "--problems", "cube-fly"], "cube-fly"),
    (["benchmark", "cube-fly"], "cube-fly"),
    (["benchmark", "pendulum", "--iterations", "x"], "--iterations"),
    (["benchmark", "pendulum", "--samples", "0"], "--samples"),
    (["benchmark", "pendulum", "--seed", "x"], "--seed"),
    (["compare", "pendulum", "--workers", "0"], "--workers"),
    (["study", "schedule", "--workers", "-2"], "--workers"),
    (["compare", "pendulum", "--dask", "--scheduler", "tcp://127.0.0.1:8786"], "--dask"),
    (["compare", "pendulum", "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1"], "--scheduler"),
    (["solve", "cube-fly"], "unknown problem name"),
    (["solve", "pendulum", "--samples", "0"], "samples"),
    (["solve", "pendulum", "--method", "sqp"], "method"),
    (["solve", "pendulum", "--param", "mass=-2"], "mass"),
    (["solve", "pendulum", "--param", "nonsense"], "--param"),
    (["compare", "pendulum", "--param", "horizon=0"], "horizon"),
    (["study", "noise"], "unknown study"),
    (["study", "schedule", "--problems", "cartpole-friction,cube-fly"], "unknown problem name"),
    (["study", "samples", "--samples", "four"], "--samples"),
    (["study", "samples", "--samples", "1,0"], "--samples"),
    # entries given twice would be counted twice in a table; a Problem field is not a physical parameter
    (["compare", "pendulum", "--methods", "ddp,ddp"], "--methods: 'ddp' is given twice"),
    (["compare", "pendulum", "--variants", "adaptive,adaptive"], "--variants: 'adaptive' is given twice"),
    (["study", "samples", "--samples", "2,2"], "--samples: 2 is given twice"),
    (["study", "schedule", "--problems", "pendulum-friction,pendulum-friction"], "given twice"),
    (["solve", "pendulum", "--param", "mass=1", "--param", "mass=2"], "--param: mass is given twice"),
    (["solve", "pendulum", "--param", "defaults=1"], "unknown parameter 'defaults'"),
    (["solve", "cube-lift", "--param", "lift=-0.3"], "parameter lift must be > 0"),
    (["solve", "quadrotor-takeoff", "--param", "height=-1"], "parameter height must be > 0"),
    (["compare", "pendulum", "--connect-timeout", "nan"], "--connect-timeout"),
    (["compare", "pendulum", "--connect-timeout", "-1"], "--connect-timeout"),
    (["compare", "pendulum", "--connect-timeout", "inf"], "--connect-timeout"),
    (["compare", "pendulum", "--scheduler", " "], "--scheduler"),
]


def test_version(capsys):
    import rs_ocp

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"rs-ocp {rs_ocp.__version__}"


@pytest.mark.parametrize("argv,needle", BAD_CLI)
def test_bad_cli_input_is_refused_by_name(argv, needle, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(argv + (["--out", str(out)] if argv[0] in ("solve", "compare", "study") else []))
    err = capsys.readouterr().err
    assert code == 2 and needle in err and "Traceback" not in err, err
    assert not out.exists()


def test_out_is_checked_along_its_whole_path_before_the_solve(tmp_path, capsys):
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    for out, named in ((tmp_path / "dangling" / "run", "symbolic link"), (tmp_path / ("x" * 300) / "run", "limit")):
        assert main(["solve", "pendulum", "--max-iter", "1", "--quiet", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "--out" in err and named in err and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dangling"]


def test_an_empty_out_is_refused_not_taken_for_the_default(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["solve", "pendulum-friction", "--out", ""]) == 2
    assert "--out: empty" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_out_that_cannot_hold_results_is_refused_before_the_solve(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out in (a_file, a_file / "below"):
        assert main(["solve", "pendulum", "--max-iter", "1", "--quiet", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "--out" in err and "Traceback" not in err


def test_an_existing_result_is_kept_unless_overwrite_and_old_pictures_go(tmp_path, capsys):
    argv = ["solve", "pendulum", "--param", "horizon=20", "--max-iter", "1", "--quiet", "--out", str(tmp_path)]
    assert main(argv) == 0
    (tmp_path / "filmstrip.png").write_bytes(b"an earlier run's picture")
    assert main(argv) == 2 and "--overwrite" in capsys.readouterr().err
    assert main(argv + ["--overwrite"]) == 0
    assert not (tmp_path / "filmstrip.png").exists() and Result.load(tmp_path).iterations == 1


@pytest.mark.parametrize("name,params,needle", [
    ("pendulum", dict(friction=float("nan")), "friction"),
    ("cube-lift", dict(mass=float("nan")), "mass"),
    ("pendulum", dict(mass="1"), "mass"),
    ("quadrotor-takeoff", dict(horizon=True), "horizon"),
])
def test_problem_parameters_are_checked_by_name(name, params, needle):
    with pytest.raises((ValueError, TypeError), match=needle):
        problems.make(name, **params)


def test_problem_checks_bounds_and_a_state_assigned_later():
    p = problems.make("quadrotor-takeoff", horizon=5)
    with pytest.raises(ValueError, match="u_lower"):
        rs_ocp.Problem(**{**p.__dict__, "u_lower": p.u_upper + 1.0})
    p.x0 = p.x0.copy()
    p.x0[3:7] = [0.0, 0.0, 0.0, 2.0]   # not a unit quaternion
    with pytest.raises(ValueError, match="x0"):
        solve(p, max_iter=1)


def small_result(seed=0):
    """Two iterations of RDDP from controls that depend on the seed (so two seeds give two trajectories)."""
    us = np.random.default_rng(seed).normal(0.0, 1.0, (20, 1))
    return solve(problems.make("pendulum", horizon=20), smoothing=Smoothing(2), seed=seed, max_iter=2, us_init=us)


@pytest.mark.parametrize("fails", ["npz", "json"])
def test_a_save_cut_short_leaves_the_previous_result_whole(tmp_path, monkeypatch, fails):
    """A disk that fills while trajectory.npz is written, or later, while result.json is (issue 36's loss
    path 4: solve --overwrite then left the new npz beside the old json, and neither loaded): the folder still
    holds the earlier result, complete, and no temporary file."""
    first = small_result(0)
    first.save(tmp_path)

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", full_disk) if fails == "npz" else \
        monkeypatch.setattr(result_module.json, "dumps", full_disk)
    with pytest.raises(OSError):
        small_result(1).save(tmp_path)
    monkeypatch.undo()
    back = Result.load(tmp_path)
    np.testing.assert_array_equal(back.us, first.us)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json", "trajectory.npz"]


@pytest.mark.parametrize("damage", ["truncated json", "empty npz", "garbled npz", "missing npz", "mixed runs",
                                    "not a result"])
def test_load_names_the_file_and_what_is_wrong(tmp_path, damage):
    small_result(0).save(tmp_path)
    js, npz = tmp_path / "result.json", tmp_path / "trajectory.npz"
    if damage == "truncated json":
        js.write_text(js.read_text()[:100])
    elif damage == "empty npz":
        npz.write_bytes(b"")
    elif damage == "garbled npz":
        npz.write_bytes(os.urandom(300))
    elif damage == "missing npz":
        npz.unlink()
    elif damage == "mixed runs":
        other = tmp_path / "other"
        small_result(1).save(other)
        (other / "trajectory.npz").replace(npz)
    else:
        js.write_text(json.dumps({"schema": "something/else"}))
    with pytest.raises(ResultFileError) as info:
        Result.load(tmp_path)
    assert ("result.json" if "json" in damage or damage == "not a result" else "trajectory.npz") in str(info.value)


@pytest.mark.parametrize("key,value,named", [
    ("iterations", "12", "'iterations' must be int"), ("success", 1, "'success' must be bool"),
    ("samples", True, "'samples' must be int"), ("cost", "0.5", "'cost' must be int or float"),
    ("extra", [], "'extra' must be dict"), ("x_final", ["a"], "'x_final' must be a list of numbers"),
    ("history", [{"iteration": 0}], "history[0] is not an iteration record"),
    ("history", [7], "history[0] is not an iteration record"), ("status", None, "'status' must be str"),
])
def test_load_names_a_field_of_the_wrong_type(tmp_path, key, value, named):
    small_result(0).save(tmp_path)
    js = tmp_path / "result.json"
    doc = json.loads(js.read_text())
    doc[key] = value
    js.write_text(json.dumps(doc))
    with pytest.raises(ResultFileError, match=re.escape(named)) as info:
        Result.load(tmp_path)
    assert "result.json" in str(info.value)


def test_without_its_array_record_another_runs_trajectory_is_refused(tmp_path):
    """A result.json of an older schema (no "arrays" record) is still checked against its trajectory: the final
    state of the npz must be its x_final."""
    small_result(0).save(tmp_path)
    small_result(1).save(tmp_path / "other")
    js = tmp_path / "result.json"
    doc = json.loads(js.read_text())
    del doc["arrays"]
    js.write_text(json.dumps(doc))
    assert Result.load(tmp_path).iterations == small_result(0).iterations     # its own trajectory: loaded
    (tmp_path / "other" / "trajectory.npz").replace(tmp_path / "trajectory.npz")
    with pytest.raises(ResultFileError, match="mixes two runs"):
        Result.load(tmp_path)


def small_runs(seeds: int, root):
    """(run, folder) jobs of a 2-iteration RDDP on a 20-node pendulum, one per seed."""
    return [(Run.of("pendulum", "ddp-adaptive", seed, {"horizon": 20}, samples=2, max_iter=2),
             root / "ddp-adaptive" / f"seed{seed}") for seed in range(seeds)]


def test_a_resume_loads_matching_complete_runs_and_re_solves_the_others(tmp_path):
    """A foreign run (other problem parameters), a run killed mid-save (a result.json without its npz) and a
    matching run: only the matching one is loaded, and the re-solved ones equal an uninterrupted run."""
    messages = []
    reference = execute_runs(small_runs(3, tmp_path / "a"), log=messages.append)
    runs = tmp_path / "b" / "ddp-adaptive"
    for seed, r in enumerate(reference):
        r.save(runs / f"seed{seed}")
    foreign = solve(problems.make("pendulum", horizon=20, mass=2.0), smoothing=Smoothing(2), seed=0, max_iter=2)
    foreign.extra["fingerprint"] = reference[0].extra["fingerprint"][::-1]
    foreign.save(runs / "seed0")
    (runs / "seed1" / "trajectory.npz").unlink()            # a kill -9 between the two files
    messages.clear()
    resumed = execute_runs(small_runs(3, tmp_path / "b"), log=messages.append)
    outcomes = [m.split(": ")[0].split()[-1] + " " + m.split(": ")[1].split()[0] for m in messages if m[0] == "["]
    assert outcomes == ["seed=2 loaded", "seed=0 solved", "seed=1 solved"]
    assert any("other settings" in m for m in messages) and any("trajectory.npz" in m for m in messages)
    for a, b in zip(resumed, reference):
        np.testing.assert_array_equal(a.us, b.us)
        assert a.cost == b.cost


def test_ctrl_c_stops_at_the_end_of_the_iteration_and_keeps_the_iterate(tmp_path):
    # as in a terminal (a job started in the background by a shell has SIGINT ignored, which solve respects)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    seen = []

    def press_ctrl_c(record):
        seen.append(record)
        if record.iteration == 2:
            os.kill(os.getpid(), signal.SIGINT)

    res = solve(problems.make("pendulum", horizon=50), smoothing=Smoothing(2), seed=0, max_iter=30,
                callback=press_ctrl_c)
    assert res.status == "stopped" and res.extra["interrupted"] and res.iterations == 3
    assert res.cost == pytest.approx(seen[-1].true_cost, rel=1e-12)
    res.save(tmp_path)
    assert Result.load(tmp_path).status == "stopped"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # the handler is put back
    signal.signal(signal.SIGINT, previous)


def test_ctrl_c_in_a_benchmark_ends_it_cleanly(monkeypatch, capsys):
    """A Ctrl-C that stops one of the benchmark's solves ends the benchmark (exit 130, one line), instead of
    timing a cut-short solve."""
    from rs_ocp import bench

    def interrupted(problem, **kwargs):
        res = small_result()
        res.extra["interrupted"] = True
        return res

    monkeypatch.setattr(bench, "solve", interrupted)
    assert main(["benchmark", "pendulum", "--param", "horizon=20", "--iterations", "1", "--rounds", "1"]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "Traceback" not in err


def test_kill_9_during_a_save_then_a_resume_gives_the_uninterrupted_results(tmp_path):
    """A study process killed (SIGKILL) while it writes its first run's trajectory.npz: the folder holds no
    result.json for that run, and the resume completes with the results of an uninterrupted study."""
    import subprocess
    import sys
    import time

    ready, killed_dir = tmp_path / "ready", tmp_path / "killed"
    script = f"""
import time, numpy as np
from pathlib import Path
from tests.test_robustness import small_runs
from rs_ocp.runs import execute_runs
real = np.savez
def stalled(f, **arrays):   # writes half the file, then hangs until killed
    real(f, **arrays); f.truncate(f.tell() // 2); open({str(ready)!r}, "w").close(); time.sleep(120)
np.savez = stalled
execute_runs(small_runs(2, Path({str(killed_dir)!r})), log=print)
"""
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=Path(__file__).resolve().parents[1])
    deadline = time.time() + 120
    while not ready.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    assert ready.exists()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed_dir / "ddp-adaptive" / "seed0" / "result.json").exists()
    resumed = execute_runs(small_runs(2, killed_dir), log=lambda m: None)
    reference = execute_runs(small_runs(2, tmp_path / "whole"), log=lambda m: None)
    for a, b in zip(resumed, reference):
        np.testing.assert_array_equal(a.us, b.us)
        assert a.cost == b.cost
    assert Result.load(killed_dir / "ddp-adaptive" / "seed0").iterations == 2


USER_FILE = '''
import numpy as np
import problems
from rs_ocp.costs import Cost


def broken(mass: float = 1.0):
    return 1.0 / 0.0


def fussy(mass: float = 1.0):
    p = problems.make("pendulum", horizon=20, dt=0.02)
    p.success_fn = lambda xs, us: xs[-1, 7]          # an index error on a 2-state pendulum
    return p


def vague(mass: float = 1.0):
    p = problems.make("pendulum", horizon=20, dt=0.02)
    p.success_fn = lambda xs, us: float(xs[-1, 0])   # a number, not a bool
    return p


class Touchy(Cost):
    """The pendulum's running cost, whose derivatives divide by zero."""

    def __init__(self, inner):
        self.inner, self.ndx, self.nu = inner, inner.ndx, inner.nu

    def value(self, x, u):
        return self.inner.value(x, u)

    def derivatives(self, x, u):
        return 1.0 / 0.0


def touchy(mass: float = 1.0):
    p = problems.make("pendulum", horizon=20, dt=0.02)
    p.running_cost = Touchy(p.running_cost)
    return p


def picky(mass: float = 1.0):
    """A success criterion that raises on every smoothed run's iterates (their first control is not 0)."""
    p = problems.make("pendulum", horizon=20, dt=0.02)

    def success(xs, us):
        if us[0, 0] != 0.0:
            raise KeyError("no such key")
        return False
    p.success_fn = success
    return p
'''


@pytest.mark.parametrize("factory, named", [("broken", r"user\.py:broken raised ZeroDivisionError: float division"),
                                            ("touchy", r"user\.py:Touchy\.derivatives \(in a solve of problem "
                                                       r"'pendulum'\) raised ZeroDivisionError"),
                                            ("fussy", r"user\.py:fussy\.<locals>\.<lambda> \(the success criterion "
                                                      r"of problem 'pendulum'\) raised IndexError"),
                                            ("vague", r"user\.py:vague\.<locals>\.<lambda> .* returned float")])
def test_user_code_that_raises_is_named_by_file_and_function(tmp_path, monkeypatch, capsys, factory, named):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "user.py").write_text(USER_FILE)
    assert main(["solve", f"user.py:{factory}", "--smoothing", "none", "--quiet", "--out", "out"]) == 2
    err = capsys.readouterr().err
    assert re.search(named, err), err
    assert "Traceback" not in err and err.count("\n") == 1


def test_a_job_names_each_run_whose_user_code_raised_and_keeps_the_others(tmp_path, monkeypatch, capsys):
    """A success criterion that raises in some runs of a `compare`: each such run is named as it ends, the job
    goes on with the others and saves them, and ends on one line naming the runs not solved, exit 2."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "user.py").write_text(USER_FILE)
    code = main(["compare", "user.py:picky", "--variants", "none,adaptive", "--seeds", "2", "--out", "out"])
    captured = capsys.readouterr()
    assert code == 2, captured
    assert "Traceback" not in captured.err and captured.err.count("\n") == 1
    assert re.search(r"2 of 3 runs not solved, user code raised \(the other runs are saved\): .*picky ddp-adaptive "
                     r"seed=0, .*picky ddp-adaptive seed=1; the first: user\.py:picky\.<locals>\.success .* raised "
                     r"KeyError", captured.err), captured.err
    assert captured.out.count("not solved: user.py:picky.<locals>.success") == 2
    assert Result.load(tmp_path / "out" / "ddp-none" / "seed0").method == "ddp"
    assert not (tmp_path / "out" / "ddp-adaptive" / "seed0" / "result.json").exists()
