"""Problem: an optimal control problem  min_u  l_N(x_N) + sum_t l_t(x_t, u_t)  s.t.  x_{t+1} = f(x_t, u_t).

Shapes: x0 (nx,), xs (N+1, nx), us (N, nu).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from .validation import UserCodeError, as_finite_array, code_name, positive_int, real_number
from .costs import Cost
from .schedule import AdaptiveSchedule, FixedSchedule, NoSmoothing, Schedule
from .dynamics.base import Dynamics
from .constraints import check_constraints, max_violation


@dataclass(frozen=True)
class MethodDefaults:
    """One method's part of SolverDefaults: its sample count M, its iteration budgets (of the whole solve and
    of one sub-problem), the schedule settings in which it differs from the shared schedule (None: the
    schedule's own eps0, warmup_iters, redraws, polish), and its options (a DDPOptions for "ddp", an IpoptOptions
    for "ipopt"; None: the method's defaults). A direct method's iterates are infeasible until they converge
    and it keeps one draw of the samples per sub-problem, so Ipopt often needs budgets, samples or redraws of
    its own (docs/tutorials/direct_vs_ddp.md)."""

    samples: int = 4
    max_iter: int = 200
    max_iter_per_level: int = 50
    eps0: float | None = None
    warmup_iters: int | None = None
    redraws: int | None = None
    polish: bool | None = None
    options: object | None = None

    def __post_init__(self):
        positive_int("samples", self.samples)
        positive_int("max_iter", self.max_iter)
        positive_int("max_iter_per_level", self.max_iter_per_level)
        if self.eps0 is not None:
            real_number("eps0", self.eps0, minimum=0.0, strict=True)


IPOPT_DEFAULTS = MethodDefaults(max_iter=400, max_iter_per_level=30)


@dataclass(frozen=True)
class SolverDefaults:
    """A problem's recommended solver settings, used whenever the caller does not say otherwise: the noise
    schedule (an AdaptiveSchedule: eps0 in the units of the controls, alpha0, eps_min, alpha_min, rho, gamma,
    warm-up, redraws, polish; "fixed" takes its eps0 and alpha_min, "none" its alpha_min) and each method's
    MethodDefaults (``ddp``, ``ipopt``); ``derivation``: what rs_ocp.defaults.derive_defaults chose and why,
    for derived ones."""

    schedule: AdaptiveSchedule
    ddp: MethodDefaults = MethodDefaults()
    ipopt: MethodDefaults = IPOPT_DEFAULTS
    derivation: dict | None = field(default=None, compare=False)   # how derive_defaults chose them

    def __post_init__(self):
        if not isinstance(self.schedule, AdaptiveSchedule):
            raise TypeError(f"schedule must be a rs_ocp.AdaptiveSchedule, got {type(self.schedule).__name__}")
        for name in ("ddp", "ipopt"):
            if not isinstance(getattr(self, name), MethodDefaults):
                raise TypeError(f"{name} must be a rs_ocp.MethodDefaults, got {type(getattr(self, name)).__name__}")

    def for_method(self, method: str) -> MethodDefaults:
        """The MethodDefaults of "ddp" or "ipopt"."""
        if method not in ("ddp", "ipopt"):
            raise ValueError(f"method must be 'ddp' or 'ipopt', got {method!r}")
        return getattr(self, method)

    def schedule_for(self, kind: str, method: str) -> Schedule:
        """The schedule of a kind for a method: "none" (the true problem to alpha_min), "fixed" (eps0 to
        alpha_min) or "adaptive" (``schedule`` with the method's own eps0, warm-up, redraws and polish)."""
        s = self.schedule
        m = self.for_method(method)
        if kind == "none":
            return NoSmoothing(s.alpha_min)
        if kind == "fixed":
            return FixedSchedule(s.eps0 if m.eps0 is None else m.eps0, s.alpha_min)
        if kind == "adaptive":
            changes = {k: getattr(m, k) for k in ("eps0", "warmup_iters", "redraws", "polish")
                       if getattr(m, k) is not None}
            return replace(s, **changes)
        raise ValueError(f"schedule must be one of ('none', 'fixed', 'adaptive') or a Schedule, got {kind!r}")


def interpolated_states(state, x0: np.ndarray, x_goal: np.ndarray, horizon: int) -> np.ndarray:
    """The N+1 = horizon+1 states (N+1, nx) evenly spaced on the line from x0 to x_goal in the tangent space of
    ``state`` (a StateSpace: x_t = integrate(x0, t/N difference(x0, x_goal))), a state guess for multiple
    shooting (Problem.xs_init)."""
    horizon = positive_int("horizon", horizon)
    step = state.difference(np.asarray(x0, float), np.asarray(x_goal, float)) / horizon
    return np.array([state.integrate(x0, t * step) for t in range(horizon + 1)])


@dataclass
class TrajectoryCostDerivatives:
    """J along a trajectory and its derivatives per node, in the tangent space: cost (float), lx (N+1, ndx),
    lu (N, nu), lxx (N+1, ndx, ndx), luu (N, nu, nu), lux (N, nu, ndx) (Gauss-Newton Hessians)."""

    cost: float
    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    luu: np.ndarray
    lux: np.ndarray


@dataclass
class Problem:
    """A discrete-time optimal control problem over N steps of length dt.

    ``success(xs, us)`` says whether the task was achieved; ``success_description`` says how, in words.
    ``u_lower`` / ``u_upper`` (nu,) are optional control bounds (used by the backends that support them).
    ``u_init`` (nu,) is the control the default initial guess holds at every node (zeros when None), as
    Crocoddyl's quasi-static guess holds the torques that keep a robot standing; every solver starts from it.
    ``xs_init`` (N+1, nx; x0 first) is the default state guess of multiple shooting (method "ipopt": its first
    sub-problem's shooting states where the solve is given none of us_init, xs_init and init), as CasADi Opti
    and acados users set the states' initial guess (e.g. ``interpolated_states`` from x0 to a goal); None: the
    rollout of the initial controls. DDP, single shooting, does not use it.
    ``horizon`` N counts the controls (N + 1 states); the running cost of node t is ``running_cost.at(t)``.
    ``defaults``: the recommended solver settings; None (the default): derived where they are needed
    (``with_defaults``, rs_ocp.defaults.derive_defaults). ``origin``: (factory, parameters) that built it, the factory
    as "package.module:function" and the parameters as sorted (name, value) pairs (``problems.make`` sets it;
    None otherwise), so that a worker process can build it again (rs_ocp.multistart). ``constraints``: state,
    path and terminal constraints (rs_ocp.constraints), bound by both solvers; a constrained problem succeeds
    only where the true rollout violates none by more than ``constraint_tol``.
    """

    name: str
    dynamics: Dynamics
    running_cost: Cost
    terminal_cost: Cost
    x0: np.ndarray
    horizon: int
    dt: float
    success_fn: Callable[[np.ndarray, np.ndarray], bool]
    success_description: str
    defaults: SolverDefaults | None = None
    u_lower: np.ndarray | None = None
    u_upper: np.ndarray | None = None
    params: dict = field(default_factory=dict)
    target: np.ndarray | None = None   # the task's target point in the world (3,), for pictures
    u_init: np.ndarray | None = None
    state_names: tuple[str | None, ...] | None = None   # labels of plots (default x[i], u[j]); None: not drawn
    control_names: tuple[str, ...] | None = None
    origin: tuple | None = None
    constraints: tuple = ()
    constraint_tol: float = 1e-4
    xs_init: np.ndarray | None = None

    def __post_init__(self):
        self.horizon = positive_int("horizon", self.horizon)
        self.dt = real_number("dt", self.dt, minimum=0.0, strict=True)
        self.constraint_tol = real_number("constraint_tol", self.constraint_tol, minimum=0.0, strict=True)
        self.validate()

    def validate(self) -> None:
        """Check x0 (finite, on the state manifold), the bounds (u_lower <= u_upper), u_init and xs_init
        ((N+1, nx), finite, x0 first), the costs' dimensions and the constraints
        (rs_ocp.constraints.check_constraints: shapes, nodes, a start that violates one); every solve calls it
        again, so a state assigned after construction is checked too."""
        self.x0 = as_finite_array("x0", self.x0, (self.nx,))
        self.dynamics.state.check("x0", self.x0)
        for name in ("u_lower", "u_upper", "u_init"):
            if getattr(self, name) is not None:
                setattr(self, name, as_finite_array(name, getattr(self, name), (self.nu,)))
        if self.u_lower is not None and self.u_upper is not None and np.any(self.u_lower > self.u_upper):
            raise ValueError(f"u_lower must be <= u_upper, got u_lower={self.u_lower}, u_upper={self.u_upper}")
        own_dt = getattr(self.dynamics, "dt", None)
        if own_dt is not None and abs(own_dt - self.dt) > 1e-12 * self.dt:
            raise ValueError(f"dt: the problem's dt ({self.dt}) is not its dynamics' ({own_dt}); give one value")
        for name in ("running_cost", "terminal_cost"):
            cost = getattr(self, name)
            dims = (getattr(cost, "ndx", self.dynamics.ndx), getattr(cost, "nu", self.nu))
            if dims != (self.dynamics.ndx, self.nu):
                raise ValueError(f"{name} is for (ndx, nu) = {dims}, the dynamics have "
                                 f"{(self.dynamics.ndx, self.nu)}")
        if self.xs_init is not None:
            self.xs_init = self.check_states(self.xs_init, "xs_init")
        u0 = self.u_init if self.u_init is not None else np.zeros(self.nu)
        self.constraints = check_constraints(self.constraints, self.x0, u0, self.horizon, self.dynamics.ndx,
                                             self.nu)

    def with_defaults(self) -> "Problem":
        """This problem if it has solver defaults, else a copy with defaults derived from it
        (rs_ocp.defaults.derive_defaults); ``self`` is unchanged."""
        if self.defaults is not None:
            return self
        from .defaults import derive_defaults

        return replace(self, defaults=derive_defaults(self))

    @property
    def backend(self) -> str:
        """The name of the backend this problem's dynamics run on (rs_ocp.backends)."""
        return self.dynamics.backend.name

    def on_backend(self, backend: str) -> "Problem":
        """This problem with its dynamics on ``backend`` ("auto" or a name, see rs_ocp.backends): itself when
        they already are, else a copy whose dynamics are a shallow copy bound anew; ``self`` is unchanged."""
        from .backends import AUTO, bind, choose

        if backend == AUTO or choose(self.dynamics, backend) == self.backend:
            return self
        dynamics = copy.copy(self.dynamics)
        dynamics.backend = bind(dynamics, backend)
        return replace(self, dynamics=dynamics)

    def independent_copy(self) -> "Problem":
        """A copy that shares no mutable state with this one, for a solve on another thread beside one of this:
        its dynamics a shallow copy on a backend of their own (Backend.copy_for: a compiled step of its own), its
        costs and constraints deep copies (Pinocchio Data of their own)."""
        dynamics = copy.copy(self.dynamics)
        dynamics.backend = self.dynamics.backend.copy_for(dynamics)
        return replace(self, dynamics=dynamics, running_cost=copy.deepcopy(self.running_cost),
                       terminal_cost=copy.deepcopy(self.terminal_cost), constraints=copy.deepcopy(self.constraints))

    @property
    def nx(self) -> int:
        return self.dynamics.nx

    @property
    def nu(self) -> int:
        return self.dynamics.nu

    def initial_controls(self) -> np.ndarray:
        """The default initial guess (N, nu): u_init at every node, or zeros."""
        if self.u_init is None:
            return np.zeros((self.horizon, self.nu))
        return np.tile(self.u_init, (self.horizon, 1))

    def check_controls(self, us, name: str = "us") -> np.ndarray:
        """Return us as a finite (N, nu) array, or raise naming ``name``."""
        return as_finite_array(name, us, (self.horizon, self.nu))

    def check_states(self, xs, name: str = "xs") -> np.ndarray:
        """Return xs as a finite (N+1, nx) array starting at x0, or raise naming ``name``."""
        xs = as_finite_array(name, xs, (self.horizon + 1, self.nx))
        if not np.allclose(xs[0], self.x0):
            raise ValueError(f"{name}[0] must be the problem's x0 {self.x0}, got {xs[0]}")
        return xs

    def rollout(self, us: np.ndarray) -> np.ndarray:
        """States (N+1, nx) of the true dynamics from x0 under controls us (N, nu)."""
        return self.dynamics.backend.rollout(self.x0, us)

    def cost(self, xs: np.ndarray, us: np.ndarray) -> float:
        """J(xs, us) = l_N(x_N) + sum_t l_t(x_t, u_t)."""
        return float(self.running_cost.trajectory_value(xs[:-1], us) + self.terminal_cost.value(xs[-1], None))

    def cost_derivatives(self, xs: np.ndarray, us: np.ndarray) -> "TrajectoryCostDerivatives":
        """The cost and its derivatives along a trajectory xs (N+1, nx), us (N, nu) (see
        TrajectoryCostDerivatives); the terminal node has lu, luu, lux of its own left out."""
        n, ndx, nu = self.horizon, self.dynamics.ndx, self.nu
        out = TrajectoryCostDerivatives(0.0, np.empty((n + 1, ndx)), np.empty((n, nu)), np.empty((n + 1, ndx, ndx)),
                                        np.empty((n, nu, nu)), np.empty((n, nu, ndx)))
        cost = 0.0
        for t, d in enumerate(self.running_cost.trajectory_derivatives(xs[:n], us)):
            cost += d.l
            out.lx[t], out.lu[t], out.lxx[t], out.luu[t], out.lux[t] = d.lx, d.lu, d.lxx, d.luu, d.lux
        d = self.terminal_cost.derivatives(xs[n], None)
        out.lx[n], out.lxx[n] = d.lx, d.lxx
        out.cost = float(cost + d.l)
        return out

    def true_cost(self, us: np.ndarray, xs: np.ndarray | None = None) -> float:
        """J of controls us (N, nu) on the true dynamics: of their rollout xs (N+1, nx; computed when None);
        NaN when the rollout is not finite."""
        xs = self.rollout(us) if xs is None else xs
        return self.cost(xs, us) if np.all(np.isfinite(xs)) else float("nan")

    def max_violation(self, xs: np.ndarray, us: np.ndarray) -> float:
        """The largest violation of the constraints along xs (N+1, nx), us (N, nu) (0.0 without any)."""
        return max_violation(self.constraints, xs, us)

    def true_evaluation(self, us: np.ndarray, xs: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """The true rollout of us (N, nu) and what is judged on it: (xs (N+1, nx), cost, max_violation); ``xs``:
        that rollout, where a solver has made it already."""
        with np.errstate(over="ignore", invalid="ignore"):
            xs = self.rollout(us) if xs is None else xs
            return xs, self.true_cost(us, xs), self.max_violation(xs, us)

    def rank(self, cost: float, violation: float) -> tuple[float, float]:
        """The order in which solvers prefer true iterates (smaller first): by the excess of the violation over
        constraint_tol, then by cost; non-finite values last. Without constraints: by cost."""
        excess = max(violation - self.constraint_tol, 0.0) if np.isfinite(violation) else np.inf
        return (excess, cost if np.isfinite(cost) else np.inf)

    def success(self, xs: np.ndarray, us: np.ndarray) -> bool:
        """Whether the trajectory achieves the task (see ``success_description``) and, for a constrained
        problem, violates no constraint by more than ``constraint_tol``."""
        if not np.all(np.isfinite(xs)):
            return False
        if self.constraints and not self.max_violation(xs, us) <= self.constraint_tol:
            return False
        try:
            ok = self.success_fn(xs, us)
        except Exception as exc:   # the user's code: say which function raised what
            raise UserCodeError(f"{code_name(self.success_fn)} (the success criterion of problem {self.name!r}) "
                                f"raised {type(exc).__name__}: {exc}") from exc
        if not isinstance(ok, (bool, np.bool_)):
            raise UserCodeError(f"{code_name(self.success_fn)} (the success criterion of problem {self.name!r}) "
                                f"returned {type(ok).__name__} {ok!r:.40}, not a bool")
        return bool(ok)


class TrueEvaluations:
    """``Problem.true_evaluation`` for one solve, remembering the last ``size`` controls: a solve asks for the
    same controls' true rollout several times (its line search's accepted step, the end of the sub-problem,
    the Result), and one rollout is a chain of N steps that no thread can share. The problem's dynamics must
    not change while it is in use (one solve)."""

    def __init__(self, problem: Problem, size: int = 4):
        self.problem, self.size = problem, size
        self._kept: dict[bytes, tuple[np.ndarray, float, float]] = {}

    def __call__(self, us: np.ndarray, xs: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """(xs (N+1, nx), cost, max_violation) of the controls us (N, nu), as Problem.true_evaluation."""
        us = np.ascontiguousarray(us, dtype=float)
        key = us.tobytes()
        kept = self._kept.get(key)
        if kept is None:
            kept = self.problem.true_evaluation(us, xs)
            if len(self._kept) >= self.size:
                del self._kept[next(iter(self._kept))]   # the oldest
            self._kept[key] = kept
        xs, cost, violation = kept
        return xs.copy(), cost, violation
