"""Result of a solve, one type for every backend, and its files.

``save(dir)`` writes two files:

- ``result.json``: {"schema": "rs_ocp.result/1", "problem", "method", "smoothing", "estimator", "samples",
  "seed", "status", "success", "message", "cost", "iterations", "dynamics_evals", "jacobian_evals",
  "wall_time", "max_gap", "x_final" (list, nx), "history" (list of records: "iteration", "level", "eps",
  "alpha", "smoothed_cost", "true_cost", "qu_inf", "step", "reg", "dynamics_evals", "time"), "extra" (dict)}.
  Non-finite numbers are written as null.
- ``trajectory.npz``: arrays xs (N+1, nx) and us (N, nu).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

SCHEMA = "rs_ocp.result/1"

STATUSES = {
    "converged": "the last sub-problem was solved to its precision",
    "max_iter": "the iteration budget ran out before the last sub-problem was solved",
    "stalled": "no descent step could be found even at the largest regularisation",
    "diverged": "the dynamics or the cost became non-finite",
    "solver_error": "the backend reported an error",
    "stopped": "the user's callback asked to stop",
}


@dataclass
class IterationRecord:
    """One solver iteration. Costs are J of the iterate after the step: smoothed under the iteration's
    samples, and true (rolled out on the unsmoothed dynamics). dynamics_evals and time are cumulative."""

    iteration: int
    level: int
    eps: float
    alpha: float
    smoothed_cost: float
    true_cost: float
    qu_inf: float
    step: float
    reg: float
    dynamics_evals: int
    time: float


@dataclass
class Result:
    """What a solver returns. ``success`` is the task's criterion (Problem.success) on the returned
    trajectory; ``status`` (one of STATUSES) is the solver's own account; ``cost`` is the true cost of the
    returned controls rolled out on the true dynamics; xs (N+1, nx), us (N, nu)."""

    problem: str
    method: str
    smoothing: str
    samples: int
    seed: int | None
    status: str
    success: bool
    message: str
    cost: float
    xs: np.ndarray
    us: np.ndarray
    iterations: int
    dynamics_evals: int
    jacobian_evals: int
    wall_time: float
    history: list[IterationRecord] = field(default_factory=list)
    estimator: str = "first-order"
    max_gap: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def x_final(self) -> np.ndarray:
        return self.xs[-1]

    def sub_problem_starts(self) -> list[int]:
        """Iterations at which a new sub-problem started: a smaller noise, a redraw or the polish on the true
        problem (AdaptiveSchedule)."""
        return [b.iteration for a, b in zip(self.history, self.history[1:]) if b.level != a.level]

    def to_dict(self) -> dict:
        """The JSON document of ``result.json``."""
        doc = {"schema": SCHEMA}
        for key in ("problem", "method", "smoothing", "estimator", "samples", "seed", "status", "success",
                    "message", "cost", "iterations", "dynamics_evals", "jacobian_evals", "wall_time",
                    "max_gap", "extra"):
            doc[key] = getattr(self, key)
        doc["x_final"] = self.x_final.tolist()
        doc["history"] = [asdict(r) for r in self.history]
        return _finite_or_null(doc)

    def save(self, directory: str | Path) -> Path:
        """Write result.json and trajectory.npz into ``directory`` (created if missing); returns it."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "result.json").write_text(json.dumps(self.to_dict(), indent=1))
        np.savez(directory / "trajectory.npz", xs=self.xs, us=self.us)
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> "Result":
        """Read a Result written by ``save``."""
        directory = Path(directory)
        doc = json.loads((directory / "result.json").read_text())
        if doc.get("schema") != SCHEMA:
            raise ValueError(f"directory: {directory / 'result.json'} is not a {SCHEMA} document")
        arrays = np.load(directory / "trajectory.npz")
        history = [IterationRecord(**{k: _nan_if_none(v) for k, v in r.items()}) for r in doc["history"]]
        fields = {k: doc[k] for k in ("problem", "method", "smoothing", "estimator", "samples", "seed", "status",
                                      "success", "message", "iterations", "dynamics_evals", "jacobian_evals",
                                      "wall_time", "extra")}
        fields.update(cost=_nan_if_none(doc["cost"]), max_gap=_nan_if_none(doc["max_gap"]))
        return cls(xs=arrays["xs"], us=arrays["us"], history=history, **fields)


def summarize(results: list[Result]) -> dict:
    """Statistics of several runs of one variant: seeds, success_rate, median_cost, median_iterations,
    median_dynamics_evals, median_jacobian_evals, median_wall_time, max_gap."""
    def median(key):
        return float(np.median([getattr(r, key) for r in results]))

    return dict(seeds=len(results), success_rate=float(np.mean([r.success for r in results])),
                median_cost=median("cost"), median_iterations=median("iterations"),
                median_dynamics_evals=median("dynamics_evals"), median_jacobian_evals=median("jacobian_evals"),
                median_wall_time=median("wall_time"), max_gap=float(np.max([r.max_gap for r in results])))


def _finite_or_null(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_null(v) for v in obj]
    if isinstance(obj, np.generic):
        return _finite_or_null(obj.item())
    return obj


def _nan_if_none(value):
    return math.nan if value is None else value
