"""Studies save their raw Results and redraw from them without re-running."""

import json

from rs_ocp import Result
from rs_ocp.studies import samples_study


def test_samples_study_saves_and_resumes(tmp_path):
    lines = []
    rows = samples_study(tmp_path, "pendulum", sample_counts=(1, 2), seeds=2, log=lines.append)
    assert [r["samples"] for r in rows] == [1, 2] and all(0.0 <= r["success_rate"] <= 1.0 for r in rows)
    first = Result.load(tmp_path / "M2" / "seed1")
    assert first.samples == 2 and first.seed == 1
    assert (tmp_path / "samples.png").stat().st_size > 5000
    assert json.loads((tmp_path / "summary.json").read_text()) == rows
    again = samples_study(tmp_path, "pendulum", sample_counts=(1, 2), seeds=2, log=lines.append)
    assert again == rows                                    # loaded, not re-solved: identical wall times


def test_baselines_study_table(tmp_path):
    import pytest

    pytest.importorskip("crocoddyl")
    from rs_ocp.studies import baselines_study

    rows = baselines_study(tmp_path, ["pendulum-friction"], seeds=1, log=lambda s: None)
    by_variant = {r["variant"]: r for r in rows}
    assert set(by_variant) == {"crocoddyl-ddp", "crocoddyl-fddp", "ddp", "rddp-adaptive"}
    for v in ("crocoddyl-ddp", "crocoddyl-fddp", "ddp"):
        assert by_variant[v]["success_rate"] == 0.0 and by_variant[v]["median_cost"] == 8.0
    assert (tmp_path / "summary.md").read_text().count("|") > 20


def test_estimator_study_runs_both_estimators(tmp_path):
    from rs_ocp.studies import estimator_study

    rows = estimator_study(tmp_path, ["pendulum"], seeds=1, log=lambda s: None)
    first, zero = rows
    assert (first["estimator"], zero["estimator"]) == ("first-order", "zero-order")
    assert Result.load(tmp_path / "pendulum" / "zero-order" / "seed0").estimator == "zero-order"
    assert first["success_rate"] == 1.0            # the first-order estimator swings the pendulum up
    assert "| pendulum | zero-order |" in (tmp_path / "summary.md").read_text()
