"""Result of a solve, one type for every backend, and its files.

``save(dir)`` writes two files:

- ``result.json``: {"schema": "rs_ocp.result/1", "problem", "method", "backend", "smoothing", "estimator",
  "samples", "seed", "status", "success", "message", "cost", "iterations", "dynamics_evals", "jacobian_evals",
  "wall_time", "max_gap", "max_violation", "x_final" (list, nx), "history" (list of records: "iteration", "level",
  "eps", "alpha", "smoothed_cost", "true_cost", "qu_inf", "step", "reg", "dynamics_evals", "time", "samples",
  "noise_floor", "violation"), "extra" (dict:
  "backend", what ran: {"name", and for DDP "costs", "backward", "line_search"}; "problem_params", the
  problem's parameters; "defaults", the solver defaults it ran with (derived ones included); "sub_problems",
  how each sub-problem ended (level, eps, alpha, status: "converged" when ||Q_u||_inf < alpha, with that
  qu_inf, or "max_iter"..., and the iterations so far); "first_success", the number of iterations after which the
  true rollout of an iterate first met the task's criterion (0: the initial guess did; null: none did); "starts",
  each start's outcome of a multi-start solve (see rs_ocp.multistart); "contact_solve", for dynamics with a
  contact solve, {"steps", "at_cap", "fallbacks"}: the steps the solve made (every sample, rollout and polish),
  those whose PGS ran to its iteration cap and those that kept PGS's approximate impulses, no exact mode set
  found (rs_ocp.dynamics.step_data.ContactCounts); "interrupted", the signal that stopped it
  ("SIGINT" for a Ctrl-C, "SIGTERM"); what a study adds), "arrays" (the shapes of xs and us and the SHA-256 of their
  bytes)}. Non-finite numbers are written as null.
- ``trajectory.npz``: arrays xs (N+1, nx) and us (N, nu), and each array of ``sensitivities`` under its key
  prefixed by "sensitivity_".

Both files are written to temporary files beside them and, once both are complete, renamed into place (atomic
on POSIX), the npz first and result.json last: a write that fails leaves the folder as it was, and a folder
whose result.json exists holds a complete result or a detectably inconsistent one; ``load`` checks the arrays
against result.json and raises ResultFileError, naming the file, for anything missing, truncated or
inconsistent. ``write_atomic`` / ``write_text_atomic`` do the same for any file (summaries, figures).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import MISSING, asdict, astuple, dataclass, field, fields
from pathlib import Path

import numpy as np

from .validation import as_finite_array

SCHEMA = "rs_ocp.result/1"



class ResultFileError(ValueError):
    """A result folder that cannot be loaded: missing, truncated, garbled or inconsistent files. The message
    names the file and what is wrong."""


class WriteError(OSError):
    """A file that could not be written (a full disk, a file-size limit, a read-only folder): the message names
    the file, its folder, the system's reason, and that the file's earlier copy there is unchanged."""

    def __str__(self) -> str:   # the message alone, also where errno and filename are set
        return str(self.args[0])


STATUSES = {
    "converged": "the last sub-problem was solved to its precision",
    "max_iter": "the iteration budget ran out before the last sub-problem was solved",
    "stalled": "no descent step could be found even at the largest regularisation",
    "diverged": "the dynamics or the cost became non-finite",
    "solver_error": "the backend reported an error",
    "stopped": "the user's callback or a Ctrl-C (SIGINT) asked to stop",
}


@dataclass(eq=False)
class IterationRecord:
    """One solver iteration. Costs are J of the iterate after the step: smoothed under the iteration's
    samples, and true (rolled out on the unsmoothed dynamics). dynamics_evals and time are cumulative.
    samples: the M of the iteration (0 where the backend does not say); noise_floor: the Monte-Carlo noise
    floor of ||Q_u||_inf when the DDP backend estimated it at this iteration (else NaN); violation: the largest
    constraint violation of the iterate's true rollout (0 without constraints; NaN where not computed)."""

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
    samples: int = 0
    noise_floor: float = float("nan")
    violation: float = float("nan")

    def __eq__(self, other) -> bool:
        """Field by field, a NaN equal to a NaN (a quantity not estimated, a cost that diverged)."""
        if not isinstance(other, IterationRecord):
            return NotImplemented
        return all(a == b or (a != a and b != b) for a, b in
                   zip(astuple(self), astuple(other)))


@dataclass
class Result:
    """What a solver returns. ``success`` is the task's criterion (Problem.success) on the returned
    trajectory; ``status`` (one of STATUSES) is the solver's own account; ``cost`` is the true cost of the
    returned controls rolled out on the true dynamics; xs (N+1, nx), us (N, nu); ``backend`` the
    implementation that ran (rs_ocp.backends; "" in results saved before it was recorded); ``max_violation``
    the largest violation of the problem's constraints on that rollout (0 without any); ``sensitivities``
    arrays of the solution: DDP's last backward pass's gains "K" (N, nu, ndx) and feed-forward "k" (N, nu),
    Ipopt's multipliers of the dynamics "lam_dynamics" (N, ndx) and of the control bounds "lam_controls"
    (N, nu), and both methods' multipliers of constraint k, "lam_constraint_<k>" (nodes, dim), in one
    convention (L = J + lambda . g, lambda >= 0 on an active g <= 0)."""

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
    backend: str = ""
    max_violation: float = 0.0
    sensitivities: dict = field(default_factory=dict)

    @property
    def x_final(self) -> np.ndarray:
        return self.xs[-1]

    def sub_problem_starts(self) -> list[int]:
        """Iterations at which a new sub-problem started: a smaller noise, a redraw or the polish on the true
        problem (AdaptiveSchedule)."""
        return [b.iteration for a, b in zip(self.history, self.history[1:]) if b.level != a.level]

    def closed_loop(self, problem, x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The policy u_t = us_t + K_t (x_t (-) xs_t) (clipped to the problem's control bounds) rolled out on
        the true dynamics of ``problem`` from x0 (nx,) (problem.x0 when None): (xs (N+1, nx), us (N, nu)).
        From the Result's own start it replays the Result exactly; from a perturbed one the gains K_t
        ((N, nu, ndx)) pull the motion back to the Result's: DDP's last backward pass's, or for a Result
        without them (Ipopt's) the time-varying LQR gains of the true dynamics linearized along it
        (rs_ocp.solvers.ddp.feedback_gains)."""
        x = problem.x0 if x0 is None else as_finite_array("x0", x0, (problem.nx,))
        gains = self.sensitivities.get("K")
        if gains is None:
            from .solvers.ddp import feedback_gains

            gains = feedback_gains(problem, self.us)
        state = problem.dynamics.state
        lower = problem.u_lower if problem.u_lower is not None else -np.inf
        upper = problem.u_upper if problem.u_upper is not None else np.inf
        xs, us = np.empty_like(self.xs), np.empty_like(self.us)
        xs[0] = x
        for t in range(len(self.us)):
            us[t] = np.clip(self.us[t] + gains[t] @ state.difference(self.xs[t], xs[t]), lower, upper)
            xs[t + 1] = problem.dynamics.step(xs[t], us[t])
        return xs, us

    def to_dict(self) -> dict:
        """The JSON document of ``result.json``."""
        doc = {"schema": SCHEMA}
        for key in ("problem", "method", "backend", "smoothing", "estimator", "samples", "seed", "status", "success",
                    "message", "cost", "iterations", "dynamics_evals", "jacobian_evals", "wall_time",
                    "max_gap", "max_violation", "extra"):
            doc[key] = getattr(self, key)
        doc["x_final"] = self.x_final.tolist()
        doc["history"] = [asdict(r) for r in self.history]
        return finite_or_null(doc)

    def save(self, directory: str | Path) -> Path:
        """Write trajectory.npz, then result.json, into ``directory`` (created if missing), each atomically
        (see the module docstring); returns the directory."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        xs, us = np.ascontiguousarray(self.xs, float), np.ascontiguousarray(self.us, float)
        doc = self.to_dict()
        doc["arrays"] = {"xs": list(xs.shape), "us": list(us.shape), "sha256": _digest(xs, us)}
        # both files complete before either replaces its old copy: a write that fails (a full disk) leaves
        # the folder's earlier result whole
        arrays = {f"{_SENSITIVITY}{k}": np.asarray(v, float) for k, v in self.sensitivities.items()}
        kept = "the folder's earlier result, if any, is unchanged"
        npz = _write_temporary(directory / "trajectory.npz", lambda f: np.savez(f, xs=xs, us=us, **arrays), kept)
        try:
            js = _write_temporary(directory / "result.json", lambda f: f.write(json.dumps(doc, indent=1).encode()),
                                  kept)
        except BaseException:
            _remove(npz)
            raise
        os.replace(npz, directory / "trajectory.npz")
        os.replace(js, directory / "result.json")
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> "Result":
        """Read a Result written by ``save``; ResultFileError (naming the file) if it cannot."""
        directory = Path(directory)
        path = directory / "result.json"
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ResultFileError(f"{path}: cannot be read as a result ({type(exc).__name__}: {exc})") from None
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
            raise ResultFileError(f"{path}: not a {SCHEMA} document")
        npz = directory / "trajectory.npz"
        try:
            with np.load(npz) as arrays:
                xs, us = arrays["xs"], arrays["us"]
                sensitivities = {k[len(_SENSITIVITY):]: arrays[k] for k in arrays.files if k.startswith(_SENSITIVITY)}
        except Exception as exc:   # numpy raises OSError, EOFError, BadZipFile, KeyError, ValueError...
            raise ResultFileError(f"{npz}: cannot be read ({type(exc).__name__}: {exc})") from None
        _check_fields(path, doc)
        expected = doc.get("arrays")
        final = np.array([np.nan if v is None else v for v in doc["x_final"]], float)
        if expected is None and (xs.ndim != 2 or xs.shape[1] != len(final) or
                                 not np.allclose(xs[-1], final, equal_nan=True)):
            raise ResultFileError(f"{npz}: its final state is not {path}'s x_final: the folder mixes two runs")
        if expected is not None and (list(xs.shape) != expected.get("xs") or list(us.shape) != expected.get("us")
                                     or _digest(xs, us) != expected.get("sha256")):
            raise ResultFileError(f"{npz}: its arrays (xs {xs.shape}, us {us.shape}) are not the ones {path} "
                                  f"was written with: the folder mixes two runs or a write was cut short")
        try:
            history = [IterationRecord(**{k: _nan_if_none(v) for k, v in r.items()}) for r in doc["history"]]
            fields = {k: doc[k] for k in ("problem", "method", "smoothing", "estimator", "samples", "seed",
                                          "status", "success", "message", "iterations", "dynamics_evals",
                                          "jacobian_evals", "wall_time", "extra")}
            fields.update(cost=_nan_if_none(doc["cost"]), max_gap=_nan_if_none(doc["max_gap"]),
                          backend=doc.get("backend", ""), max_violation=_nan_if_none(doc.get("max_violation", 0.0)))
        except (KeyError, TypeError, AttributeError) as exc:
            raise ResultFileError(f"{path}: incomplete or malformed result ({type(exc).__name__}: {exc})") from None
        return cls(xs=xs, us=us, history=history, sensitivities=sensitivities, **fields)


_SENSITIVITY = "sensitivity_"   # the prefix of Result.sensitivities' arrays in trajectory.npz
_REAL = (int, float, type(None))   # null: a non-finite number (to_dict)
FIELD_TYPES = {"problem": str, "method": str, "backend": str, "smoothing": str, "estimator": str, "samples": int,
               "seed": (int, type(None)), "status": str, "success": bool, "message": str, "cost": _REAL,
               "iterations": int, "dynamics_evals": int, "jacobian_evals": int, "wall_time": _REAL,
               "max_gap": _REAL, "max_violation": _REAL, "extra": dict, "x_final": list, "history": list}


def _check_fields(path: Path, doc: dict) -> None:
    """ResultFileError naming the field of ``doc`` (result.json) that is missing or of the wrong type (a count
    given as a string, a bool as a number, a record that is not one), or an iteration record with other keys."""
    for key, kind in FIELD_TYPES.items():
        if key not in doc:
            if key in ("backend", "max_violation"):   # results saved before they were recorded
                continue
            raise ResultFileError(f"{path}: field {key!r} is missing")
        value = doc[key]
        integral = kind is int or (isinstance(kind, tuple) and int in kind)
        if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool and integral):
            names = " or ".join(t.__name__ for t in (kind if isinstance(kind, tuple) else (kind,)))
            raise ResultFileError(f"{path}: field {key!r} must be {names}, got {type(value).__name__} {value!r:.60}")
    if not all(isinstance(v, _REAL) and not isinstance(v, bool) for v in doc["x_final"]):
        raise ResultFileError(f"{path}: field 'x_final' must be a list of numbers")
    names = {f.name for f in fields(IterationRecord)}
    required = {f.name for f in fields(IterationRecord) if f.default is MISSING}
    for k, record in enumerate(doc["history"]):
        if not isinstance(record, dict) or not required <= set(record) <= names or not all(
                isinstance(v, _REAL) and not isinstance(v, bool) for v in record.values()):
            raise ResultFileError(f"{path}: history[{k}] is not an iteration record (numbers under the keys "
                                  f"{', '.join(sorted(required))})")


def _digest(xs: np.ndarray, us: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in (xs, us):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def write_atomic(path: str | Path, write) -> None:
    """write(file) into a temporary file beside ``path``, flushed to disk, then renamed onto ``path`` with the
    mode of a new file under the umask (0644 under 022: mkstemp's own is 0600); on any error the temporary
    file is removed and ``path`` is left as it was."""
    path = Path(path)
    os.replace(_write_temporary(path, write), path)


def write_text_atomic(path: str | Path, text: str) -> None:
    """``text`` into ``path`` atomically (write_atomic)."""
    write_atomic(path, lambda f: f.write(text.encode()))


def _write_temporary(path: Path, write, kept: str = "") -> str:
    """The name of a complete temporary file beside ``path`` holding what write(file) wrote; WriteError (its
    message ends on ``kept``, default: ``path``'s earlier copy is unchanged) where the system refuses."""
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise write_error(path, exc, kept) from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        _remove(tmp)
        raise write_error(path, exc, kept) from None
    except BaseException:
        _remove(tmp)
        raise
    return tmp


def write_error(path: Path, exc: OSError, kept: str = "") -> WriteError:
    """``exc``, raised writing ``path``, as a WriteError naming the file and its folder (``kept``: what is
    unchanged, default: the file's earlier copy)."""
    error = WriteError(f"cannot write {path.name} in {path.parent}: {exc.strerror or exc}; "
                       f"{kept or 'its earlier copy there, if any, is unchanged'}")
    error.errno, error.filename = exc.errno, str(path)
    return error


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def summarize(results: list[Result]) -> dict:
    """Statistics of several runs of one variant: seeds, success_rate, median_cost, median_iterations,
    median_first_success (iterations until the true rollout first met the criterion, a run that never did
    counting as infinite), median_dynamics_evals, median_jacobian_evals, median_wall_time, max_gap."""
    def median(key):
        return float(np.median([getattr(r, key) for r in results]))

    first = [r.extra.get("first_success") for r in results]
    return dict(seeds=len(results), success_rate=float(np.mean([r.success for r in results])),
                median_cost=median("cost"), median_iterations=median("iterations"),
                median_first_success=float(np.median([math.inf if f is None else f for f in first])),
                median_dynamics_evals=median("dynamics_evals"), median_jacobian_evals=median("jacobian_evals"),
                median_wall_time=median("wall_time"), max_gap=float(np.max([r.max_gap for r in results])))


def finite_or_null(obj):
    """obj with every non-finite float (nested in dicts, lists, numpy values) as None: strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_null(v) for v in obj]
    if isinstance(obj, np.generic):
        return finite_or_null(obj.item())
    if isinstance(obj, np.ndarray):
        return finite_or_null(obj.tolist())
    return obj


def _nan_if_none(value):
    return math.nan if value is None else value
