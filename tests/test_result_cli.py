"""Result files and the rs-ocp command."""

import json

import numpy as np
import pytest

import problems
from rs_ocp import Result, ResultFileError, Smoothing, solve
from rs_ocp.cli import main


@pytest.fixture(scope="module")
def short_result():
    problem = problems.make("pendulum", horizon=60, dt=0.02)
    return solve(problem, smoothing=Smoothing(samples=2), seed=3, max_iter=6)


def test_save_load_round_trip(tmp_path, short_result):
    short_result.save(tmp_path / "r")
    back = Result.load(tmp_path / "r")
    np.testing.assert_array_equal(back.xs, short_result.xs)
    np.testing.assert_array_equal(back.us, short_result.us)
    assert back.history == short_result.history
    for key in ("problem", "method", "smoothing", "samples", "seed", "status", "success", "cost", "iterations",
                "dynamics_evals", "wall_time"):
        assert getattr(back, key) == getattr(short_result, key), key


def test_result_json_schema(tmp_path, short_result):
    short_result.save(tmp_path)
    doc = json.loads((tmp_path / "result.json").read_text())
    for key in ("problem", "method", "smoothing", "samples", "seed", "status", "success", "cost", "iterations",
                "dynamics_evals", "wall_time", "x_final", "history"):
        assert key in doc, key
    assert doc["x_final"] == short_result.xs[-1].tolist()
    assert doc["history"][0].keys() >= {"smoothed_cost", "true_cost", "qu_inf", "eps", "alpha", "step", "reg",
                                        "dynamics_evals", "time"}
    evals = [r["dynamics_evals"] for r in doc["history"]]
    assert evals == sorted(evals) and evals[-1] == doc["dynamics_evals"]


def test_load_rejects_foreign_json(tmp_path):
    (tmp_path / "result.json").write_text("{}")
    with pytest.raises(ResultFileError, match="result.json"):
        Result.load(tmp_path)


def test_cli_list(capsys):
    assert main(["list"]) == 0
    assert "pendulum" in capsys.readouterr().out


def test_cli_solve_writes_result_and_table(tmp_path, capsys):
    code = main(["solve", "pendulum", "--param", "horizon=50", "--param", "dt=0.02", "--samples", "2",
                 "--max-iter", "3", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0
    assert "||Qu||inf" in out and "success=" in out
    res = Result.load(tmp_path)
    assert res.iterations == 3 and res.samples == 2 and res.smoothing == "adaptive"
    assert (tmp_path / "convergence.png").stat().st_size > 1000


def test_iteration_records_compare_nan_equal_to_nan():
    from rs_ocp.result import IterationRecord

    fields = dict(iteration=0, level=0, eps=0.1, alpha=1e-3, smoothed_cost=1.0, true_cost=float("nan"), qu_inf=0.5,
                  step=1.0, reg=1e-9, dynamics_evals=8, time=0.0)
    assert IterationRecord(**fields) == IterationRecord(**fields)          # NaN true cost, NaN noise floor
    assert IterationRecord(**fields) != IterationRecord(**{**fields, "qu_inf": 0.4})
    assert IterationRecord(**fields) != IterationRecord(**fields, noise_floor=0.1)


USER_PROBLEM = '''
import numpy as np
import rs_ocp


def make(horizon: int = 30, dt: float = 0.05):
    dynamics = rs_ocp.LinearDynamics(np.array([[1.0, dt], [0.0, 1.0]]), np.array([[0.0], [dt]]))
    return rs_ocp.Problem(
        name="double-integrator", dynamics=dynamics, running_cost=rs_ocp.ControlCost(dynamics.state, 1, 1e-2),
        terminal_cost=rs_ocp.StateCost(dynamics.state, 1, np.array([100.0, 10.0]), np.array([1.0, 0.0])),
        x0=np.zeros(2), horizon=horizon, dt=dt, success_fn=lambda xs, us: abs(xs[-1, 0] - 1.0) < 0.05,
        success_description="x_N within 5 cm of 1", params=dict(horizon=horizon, dt=dt))
'''


def test_a_user_problem_without_defaults_runs_through_solve_and_compare(tmp_path, monkeypatch, capsys):
    """Problem(...) without defaults= is a problem whose defaults are derived where needed, without changing
    it; the documented relative FILE.py:make form runs through `solve` and `compare` (compare used to end in
    KeyError after every run was saved, and solve in AttributeError on the missing defaults)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "plain.py").write_text(USER_PROBLEM)
    import importlib.util

    spec = importlib.util.spec_from_file_location("plain", tmp_path / "plain.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    problem = module.make()
    assert problem.defaults is None
    result = solve(problem, smoothing=Smoothing(), seed=0)
    assert problem.defaults is None                       # solve derived them for itself
    assert result.extra["defaults"]["schedule"]["eps0"] > 0 and result.success
    assert main(["solve", "plain.py:make", "--smoothing", "adaptive", "--out", "solved", "--quiet"]) == 0
    assert Result.load(tmp_path / "solved").success
    assert main(["compare", "plain.py:make", "--seeds", "2", "--workers", "1", "--out", "compared"]) == 0
    summary = (tmp_path / "compared" / "summary.md").read_text()
    assert "RDDP adaptive (M=4)" in summary and "double-integrator" in summary
    # a multi-start of the user's problem on two worker processes, which build it again from the file
    capsys.readouterr()
    assert main(["solve", "plain.py:make", "--starts", "3", "--workers", "2", "--quiet", "--out", "starts"]) == 0
    table = capsys.readouterr().out
    rows = [line.split() for line in table.splitlines() if line.split()[:1] in (["0"], ["1"], ["2"])]
    assert len(rows) == 3 and table.count("<- returned") == 1
    multi = Result.load(tmp_path / "starts")
    assert [s["start"] for s in multi.extra["starts"]] == [0, 1, 2] and multi.success
    assert main(["solve", "plain.py:make", "--workers", "2", "--out", "one"]) == 2
    assert "--starts" in capsys.readouterr().err


def test_results_are_readable_by_others_under_the_umask(tmp_path, short_result):
    """result.json and trajectory.npz get the umask's mode (0644 under umask 022), as the figures do."""
    import os

    old = os.umask(0o022)
    try:
        short_result.save(tmp_path / "r")
    finally:
        os.umask(old)
    for name in ("result.json", "trajectory.npz"):
        assert (tmp_path / "r" / name).stat().st_mode & 0o777 == 0o644, name
