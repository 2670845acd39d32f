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
