"""Studies save their raw Results, share runs between them and redraw from them without re-running."""

import json

import numpy as np
import pytest

from rs_ocp import Result
from rs_ocp.runs import Progress
from rs_ocp.cli import parse_seeds
from rs_ocp.studies import estimator_study, sample_count_study, samples_study, schedule_study, seed_list, \
    variant_key


def test_samples_study_saves_and_resumes(tmp_path):
    lines = []
    rows = samples_study(tmp_path, "pendulum", sample_counts=(1, 4), seeds=2, log=lines.append)
    assert [r["samples"] for r in rows] == [1, 4]
    for row, m in zip(rows, (1, 4)):   # each row's rate and median are those of its saved runs
        saved = [Result.load(tmp_path / "runs" / "pendulum" / ("ddp-adaptive" if m == 4 else f"ddp-adaptive-M{m}")
                             / f"seed{s}") for s in (0, 1)]
        assert row["success_rate"] == np.mean([r.success for r in saved])
        assert row["median_cost"] == pytest.approx(np.median([r.cost for r in saved]), rel=1e-12)
    first = Result.load(tmp_path / "runs" / "pendulum" / "ddp-adaptive-M1" / "seed1")
    assert first.samples == 1 and first.seed == 1
    assert Result.load(tmp_path / "runs" / "pendulum" / "ddp-adaptive" / "seed0").samples == 4   # the default M
    assert (tmp_path / "samples" / "samples.png").stat().st_size > 5000
    assert json.loads((tmp_path / "samples" / "summary.json").read_text()) == rows
    assert sum("solved" in line for line in lines) == 4 and "[4/4]" in "".join(lines)
    lines.clear()
    again = samples_study(tmp_path, "pendulum", sample_counts=(1, 4), seeds=2, log=lines.append)
    assert again == rows                                    # loaded, not re-solved: identical wall times
    assert sum("loaded" in line for line in lines) == 4


def test_sample_count_study_on_held_out_seeds(tmp_path):
    rows = sample_count_study(tmp_path, ["pendulum-friction"], sample_counts=(1,), max_samples=8, seeds=[10, 12],
                              log=lambda s: None)
    assert [r["samples"] for r in rows] == ["M=1", "M=4..8"] and all(r["seeds"] == 2 for r in rows)
    adaptive = Result.load(tmp_path / "runs" / "pendulum-friction" / "ddp-adaptive-M4-8" / "seed12")
    assert adaptive.seed == 12 and adaptive.extra["max_samples"] == 8
    assert {h.samples for h in adaptive.history} <= {4, 8} and rows[1]["median_largest_m"] in (4, 6, 8)
    assert (tmp_path / "sample-count" / "sample-count.png").stat().st_size > 10000


@pytest.mark.parametrize("text, seeds", [("3", [0, 1, 2]), ("10-12", [10, 11, 12]), ("4,7", [4, 7])])
def test_seeds_are_a_count_a_range_or_a_list(text, seeds):
    assert seed_list(parse_seeds(text)) == seeds


@pytest.mark.parametrize("text", ["0", "-2", "5-3", "x", "1,1", "2,-1", "1-x"])
def test_bad_seeds_named(text):
    with pytest.raises(ValueError, match="--seeds"):
        parse_seeds(text)
    with pytest.raises(ValueError, match="seeds"):
        seed_list([1, 1] if text == "1,1" else 0)


def test_studies_share_the_adaptive_runs(tmp_path):
    rows = schedule_study(tmp_path, ["pendulum-friction"], seeds=1, log=lambda s: None)
    by_variant = {r["variant"]: r for r in rows}
    assert set(by_variant) == {"ddp-none", "ddp-fixed", "ddp-adaptive"}
    assert by_variant["ddp-none"]["success_rate"] == 0.0 and by_variant["ddp-none"]["median_cost"] == 8.0
    assert by_variant["ddp-none"]["median_final_qu_inf"] == 0.0      # dry friction: the gradient is zero
    assert (tmp_path / "schedule" / "schedule.png").stat().st_size > 10000
    lines = []
    estimator_rows = estimator_study(tmp_path, ["pendulum-friction"], seeds=1, log=lines.append)
    assert "loaded" in lines[0] and "solved" in lines[1]    # first-order = the schedule study's adaptive run
    assert estimator_rows[0]["median_cost"] == by_variant["ddp-adaptive"]["median_cost"]
    assert Result.load(tmp_path / "runs" / "pendulum-friction" / "ddp-adaptive-zero-order" / "seed0"
                       ).estimator == "zero-order"
    assert "| pendulum-friction | zero-order |" in (tmp_path / "estimator" / "summary.md").read_text()
    assert (tmp_path / "estimator" / "estimator.png").stat().st_size > 10000


def test_baselines_study_table(tmp_path):
    from rs_ocp.studies import baselines_study

    rows = baselines_study(tmp_path, ["pendulum-friction"], seeds=1, log=lambda s: None)
    by_variant = {r["variant"]: r for r in rows}
    assert set(by_variant) == {"crocoddyl-ddp", "crocoddyl-fddp", "ddp-none", "ddp-adaptive"}
    for v in ("crocoddyl-ddp", "crocoddyl-fddp", "ddp-none"):
        assert by_variant[v]["success_rate"] == 0.0 and by_variant[v]["median_cost"] == 8.0
    assert (tmp_path / "baselines" / "summary.md").read_text().count("|") > 20
    assert (tmp_path / "baselines" / "baselines.png").stat().st_size > 10000


def test_variant_keys_name_what_differs_from_the_default():
    assert variant_key("ddp", "none", 4, 4) == "ddp-none"
    assert variant_key("ddp", "adaptive", 4, 4) == "ddp-adaptive"
    assert variant_key("ipopt", "fixed", 8, 4) == "ipopt-fixed-M8"
    assert variant_key("ddp", "adaptive", 4, 4, "zero-order") == "ddp-adaptive-zero-order"


def test_progress_estimates_the_time_left_from_solved_runs_and_workers():
    class Fake:
        success, cost, iterations, status, wall_time = True, 1.0, 3, "converged", 60.0

    lines = []
    progress = Progress(4, lines.append)
    progress.report("a", Fake(), loaded=True)
    progress.report("b", Fake(), loaded=False)
    assert lines[0].startswith("[1/4] a: loaded") and "about 0s left" in lines[0]
    assert lines[1].startswith("[2/4] b: solved") and "about 2m00s left" in lines[1]
    lines.clear()
    progress = Progress(3, lines.append, workers=2)    # two runs left, two at a time
    progress.report("a", Fake(), loaded=False)
    assert "about 1m00s left" in lines[0]


@pytest.mark.parametrize("study", [schedule_study, estimator_study])
def test_an_unknown_problem_name_fails_before_any_run(study, tmp_path):
    with pytest.raises(ValueError, match="unknown problem name 'cube-fly'"):
        study(tmp_path, ["pendulum-friction", "cube-fly"], seeds=1, log=lambda s: None)
    assert not (tmp_path / "runs").exists()


def test_starts_study_sets_one_start_against_the_best_of_k(tmp_path):
    """The one-start row is the seeds' single solves (a multi-start's start 0), the best-of-K row the multi-starts'
    Results: never less successful, never costlier in median, the gaps against problems.BEST_KNOWN."""
    import problems
    import rs_ocp
    from rs_ocp.studies import starts_study

    rows = starts_study(tmp_path, ["pendulum-friction"], starts=3, seeds=[10, 11, 12], log=lambda line: None)
    one, multi = rows
    assert (one["starts"], multi["starts"]) == ("1 start", "best of 3") and one["seeds"] == 3
    single = [rs_ocp.solve(problems.make("pendulum-friction"), smoothing=rs_ocp.Smoothing(), seed=s)
              for s in (10, 11, 12)]
    assert one["median_cost"] == np.median([r.cost for r in single])
    assert one["success_rate"] == np.mean([r.success for r in single])
    assert multi["success_rate"] >= one["success_rate"] and multi["median_cost"] <= one["median_cost"]
    best = problems.BEST_KNOWN["pendulum-friction"][0]
    assert multi["gap"] == pytest.approx(multi["median_cost"] / best - 1, rel=1e-12)
    assert json.loads((tmp_path / "starts" / "summary.json").read_text())[1]["starts"] == "best of 3"
