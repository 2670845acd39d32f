"""Problems written as CasADi expressions: dynamics, costs and their exact derivatives from CasADi.

The dynamics x+ = f(x, u) (or an ODE xdot = g(x, u) and an integrator) and the costs l(x, u, t), l_N(x) are
CasADi expressions in symbols the user declares (``casadi.SX.sym``, or ``MX``); ``if_else``, ``fmax``,
``fabs`` and ``sign`` express stick/slip friction, contact and saturation, and CasADi differentiates the branch
that is active, which is what the smoothing estimators need. rs_ocp builds from them:

- ``SymbolicDynamics``: the step and its Jacobians (ndx = nx, a Euclidean state), batched over the M samples
  of a node by ``Function.map`` and evaluated through CasADi's zero-copy buffers (about 2 us a call, against
  about 120 us for an ordinary CasADi call from Python).
- ``SymbolicCost``: l, its gradient and its exact Hessian (running costs may depend on the node index t).
- ``symbolic_problem``: a Problem whose dimensions come from the symbols, whose dt is given once (a step
  written as a function of (x, u, dt), or the integrator of an ODE), with control bounds, state and control
  names, and derived solver defaults when none are given (rs_ocp.defaults).

Cost conventions (as in every rs_ocp cost): no factor 1/2, no dt on the running costs unless written in the
expression, J = l_N(x_N) + sum_{t < N} l(x_t, u_t, t) over the ``horizon`` N controls (N + 1 states).
Not thread-safe: one evaluation buffer per function (a Dask worker should run one thread).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from .validation import as_finite_array, positive_int, real_number
from .costs import Cost, CostDerivatives
from .dynamics.base import Dynamics, StateSpace
from .problem import Problem, SolverDefaults

INTEGRATORS = ("euler", "rk4")


def _symbol(name: str, value) -> ca.SX | ca.MX:
    """A CasADi column of purely symbolic entries, or TypeError / ValueError naming ``name``."""
    if not isinstance(value, (ca.SX, ca.MX)):
        raise TypeError(f"{name} must be a casadi SX or MX symbol (e.g. casadi.SX.sym({name!r}, n)), "
                        f"got {type(value).__name__}")
    if value.size2() != 1 or not value.is_valid_input():
        raise ValueError(f"{name} must be a column of symbols (casadi.SX.sym({name!r}, n)), got a "
                         f"{value.size1()}x{value.size2()} expression")
    return value


def _expression(name: str, value, rows: int, symbols: list[tuple[str, ca.SX]]) -> ca.SX | ca.MX:
    """``value`` as a CasADi column of ``rows`` entries that uses only ``symbols``; errors name ``name``."""
    if isinstance(value, (int, float, np.ndarray, list, tuple)):
        value = ca.DM(value)
    if not isinstance(value, (ca.SX, ca.MX, ca.DM)):
        raise TypeError(f"{name} must be a casadi expression, got {type(value).__name__}")
    if value.numel() != rows:
        raise ValueError(f"{name} must have {rows} entries, got a {value.size1()}x{value.size2()} expression")
    value = ca.reshape(value, rows, 1)
    if isinstance(value, ca.DM):
        return value
    try:
        ca.Function("check", [s for _, s in symbols], [value])
    except RuntimeError as exc:
        names = ", ".join(n for n, _ in symbols)
        raise ValueError(f"{name} depends on symbols other than {names}: {str(exc).splitlines()[-1]}") from None
    return value


def _as_sx(function: ca.Function) -> ca.Function:
    """An MX-built function expanded to SX (scalar operations): what the batched layers are built from."""
    return function.expand() if function.is_a("MXFunction") else function


class _Evaluator:
    """A CasADi Function evaluated through its zero-copy buffer: inputs and outputs as flat numpy arrays
    (column-major, CasADi's order)."""

    def __init__(self, function: ca.Function):
        self.function = function
        self.buffer, self.trigger = function.buffer()
        self.inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        for i, a in enumerate(self.inputs):
            self.buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self.buffer.set_res(i, memoryview(a))

    def __call__(self, *args) -> list[np.ndarray]:
        for target, value in zip(self.inputs, args):
            target[:] = np.ravel(value)
        self.trigger()
        return self.outputs


class SymbolicDynamics(Dynamics):
    """x+ = f(x, u) from CasADi symbols x (nx, 1), u (nu, 1) and an expression x_next (nx entries); Jacobians
    Fx (nx, nx) and Fu (nx, nu) by CasADi's automatic differentiation (of the active branch of if_else /
    fmax / fabs / sign). The state space is Euclidean (ndx = nx). Backends: "casadi" (the smoothing layer and
    DDP's line search as batched CasADi functions, rs_ocp.backends.casadi) or "reference"."""

    backends = ("casadi", "reference")

    def __init__(self, x, u, x_next):
        self.x_sym, self.u_sym = _symbol("x", x), _symbol("u", u)
        nx, nu = x.size1(), u.size1()
        expr = _expression("the step x_next", x_next, nx, [("x", x), ("u", u)])
        self.state, self.nu = StateSpace(nx), nu
        dense = ca.densify   # the buffers hold every entry, structural zeros included
        self.step_function = _as_sx(ca.Function("step", [x, u], [dense(expr)], ["x", "u"], ["x_next"]))
        self.linearize_function = _as_sx(ca.Function(
            "linearize", [x, u], [dense(expr), dense(ca.jacobian(expr, x)), dense(ca.jacobian(expr, u))],
            ["x", "u"], ["x_next", "fx", "fu"]))
        self._step = _Evaluator(self.step_function)
        self._linearize = _Evaluator(self.linearize_function)
        self._batched: dict[tuple[str, int], _Evaluator] = {}

    def _mapped(self, kind: str, m: int) -> _Evaluator:
        key = (kind, m)
        if key not in self._batched:
            base = self.step_function if kind == "step" else self.linearize_function
            self._batched[key] = _Evaluator(base.map(m))
        return self._batched[key]

    def step(self, x, u):
        return self._step(x, u)[0].copy()

    def linearize(self, x, u):
        x_next, fx, fu = self._linearize(x, u)
        nx, nu = self.nx, self.nu
        return x_next.copy(), fx.reshape(nx, nx, order="F").copy(), fu.reshape(nu, nx).T.copy()

    def step_batch(self, x, us):
        m = len(us)
        return self._mapped("step", m)(np.tile(x, m), us)[0].reshape(m, self.nx).copy()

    def linearize_batch(self, x, us):
        m, nx, nu = len(us), self.nx, self.nu
        x_next, fx, fu = self._mapped("linearize", m)(np.tile(x, m), us)
        return (x_next.reshape(m, nx).copy(), fx.reshape(m, nx, nx).transpose(0, 2, 1).copy(),
                fu.reshape(m, nu, nx).transpose(0, 2, 1).copy())

    @classmethod
    def from_ode(cls, x, u, xdot, dt: float, integrator: str = "rk4") -> "SymbolicDynamics":
        """The step of the ODE xdot = g(x, u) over dt by explicit Euler or classical Runge-Kutta 4, with the
        control held over the step."""
        x, u = _symbol("x", x), _symbol("u", u)
        dt = real_number("dt", dt, minimum=0.0, strict=True)
        g = ca.Function("ode", [x, u], [_expression("the ODE xdot", xdot, x.size1(), [("x", x), ("u", u)])])
        if integrator == "euler":
            x_next = x + dt * g(x, u)
        elif integrator == "rk4":
            k1 = g(x, u)
            k2 = g(x + dt / 2 * k1, u)
            k3 = g(x + dt / 2 * k2, u)
            k4 = g(x + dt * k3, u)
            x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        else:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
        return cls(x, u, x_next)


@dataclass(frozen=True)
class Residual:
    """A least-squares cost term weight * ||r||^2 of a residual expression r, whose Hessian is taken as
    Gauss-Newton's 2 weight J^T J (J = dr/d(x, u)), as Crocoddyl's residual costs are: positive
    semi-definite, and what a tracking cost wants."""

    residual: object
    weight: float = 1.0


class SymbolicCost(Cost):
    """A cost l(x, u, t) (running) or l(x) (terminal: ``u`` None) from CasADi: ``expression`` is a scalar
    expression (gradient and exact Hessian by CasADi), a Residual (Gauss-Newton Hessian) or a list of them,
    summed. Derivatives: lx (nx,), lu (nu,), lxx (nx, nx), luu (nu, nu), lux (nu, nx). ``t``: an optional
    scalar symbol, the node index 0..N-1 (times dt is the time), for costs that vary along the horizon;
    ``at(t)`` gives the cost of node t."""

    def __init__(self, x, u, expression, t=None, name: str = "cost", nu: int | None = None):
        self.x_sym = _symbol("x", x)
        self.u_sym = None if u is None else _symbol("u", u)
        self.t_sym = None if t is None else _symbol("t", t)
        if self.t_sym is not None and self.t_sym.size1() != 1:
            raise ValueError(f"t must be a scalar symbol, got {self.t_sym.size1()} entries")
        self.ndx = x.size1()
        self._nu_in = 0 if u is None else u.size1()       # the expression's control entries
        self.nu = self._nu_in if nu is None else nu         # the problem's (a terminal cost has none of its own)
        symbols = [("x", x)] + ([("u", u)] if u is not None else []) + ([("t", t)] if t is not None else [])
        z = ca.vertcat(x, u) if u is not None else x
        terms = list(expression) if isinstance(expression, (list, tuple)) else [expression]
        if not terms:
            raise ValueError(f"{name} must hold at least one term")
        value, grad, hess = 0, ca.SX.zeros(z.size1()) if isinstance(z, ca.SX) else ca.MX.zeros(z.size1()), 0
        for term in terms:
            if isinstance(term, Residual):
                weight = real_number(f"{name}: a Residual's weight", term.weight, minimum=0.0)
                r = term.residual
                if isinstance(r, (int, float, np.ndarray, list, tuple)):
                    r = ca.DM(r)
                if not isinstance(r, (ca.SX, ca.MX, ca.DM)):
                    raise TypeError(f"{name}: a Residual's residual must be a casadi expression, got "
                                    f"{type(r).__name__}")
                r = _expression(f"{name}: a Residual's residual", r, r.numel(), symbols)
                jac = ca.jacobian(r, z)
                value += weight * ca.sumsqr(r)
                grad += 2 * weight * jac.T @ r
                hess += 2 * weight * jac.T @ jac
            else:
                expr = _expression(name, term, 1, symbols)
                value += expr
                grad += ca.gradient(expr, z)
                hess += ca.hessian(expr, z)[0]
        placeholder = type(x).sym
        inputs = [x, u if u is not None else placeholder("u", 0), t if t is not None else placeholder("t", 1)]
        dense = ca.densify   # the buffers hold every entry, structural zeros included
        hess = hess + ca.DM.zeros(z.size1(), z.size1())
        label = name.replace(" ", "_")
        self.function = _as_sx(ca.Function(label, inputs, [dense(value), dense(grad), dense(hess)]))
        self._eval = _Evaluator(self.function)
        self.value_function = _as_sx(ca.Function(label + "_value", inputs, [dense(value)]))   # (x, u, t) -> l
        self._value = _Evaluator(self.value_function)
        self._mapped: dict[tuple[str, int], _Evaluator] = {}
        self.node = 0.0

    def _trajectory(self, kind: str, n: int, xs, us) -> list[np.ndarray]:
        """The value (or every derivative) at nodes t = 0..n-1 in one mapped call."""
        if (kind, n) not in self._mapped:
            base = self._value.function if kind == "value" else self.function
            self._mapped[(kind, n)] = _Evaluator(base.map(n))
        controls = np.zeros(0) if self._nu_in == 0 else us
        return self._mapped[(kind, n)](xs, controls, np.arange(n, dtype=float))

    def trajectory_value(self, xs, us):
        return float(np.sum(self._trajectory("value", len(xs), xs, us)[0])) if len(xs) else 0.0

    def trajectory_derivatives(self, xs, us):
        n, nx, m = len(xs), self.ndx, self._nu_in
        if n == 0 or m == 0:
            return super().trajectory_derivatives(xs, us)
        l, grad, hess = self._trajectory("derivatives", n, xs, us)
        grad = grad.reshape(n, nx + m)
        hess = hess.reshape(n, nx + m, nx + m).transpose(0, 2, 1)
        return [CostDerivatives(float(l[t]), grad[t, :nx], grad[t, nx:], hess[t, :nx, :nx], hess[t, nx:, nx:],
                                hess[t, nx:, :nx]) for t in range(n)]

    def at(self, t: int) -> "Cost":
        """The cost of node t (itself when it does not depend on t)."""
        if self.t_sym is None:
            return self
        view = object.__new__(SymbolicCost)
        view.__dict__.update(self.__dict__)
        view.node = float(t)
        return view

    def _control(self, u) -> np.ndarray:
        return np.zeros(0) if self._nu_in == 0 or u is None else u

    def value(self, x, u):
        return float(self._value(x, self._control(u), self.node)[0][0])

    def derivatives(self, x, u):
        nx, m = self.ndx, self._nu_in
        l, grad, hess = self._eval(x, self._control(u), self.node)
        hess = hess.reshape(nx + m, nx + m, order="F")
        if m == 0:   # a terminal cost: no control derivatives
            out = self._zero(float(l[0]))
            out.lx[:], out.lxx[:] = grad[:nx], hess[:nx, :nx]
            return out
        return CostDerivatives(float(l[0]), grad[:nx].copy(), grad[nx:].copy(), hess[:nx, :nx].copy(),
                               hess[nx:, nx:].copy(), hess[nx:, :nx].copy())


def symbolic_constraint(expression, x, u=None, *, kind: str = "inequality", terminal: bool = False, nodes=None,
                        name: str = "symbolic"):
    """A constraint (rs_ocp.constraints) from a CasADi expression in the symbols x (and u, for a path
    constraint that uses the control): ``expression <= 0`` for kind "inequality", ``= 0`` for "equality",
    with its exact Jacobians from CasADi. Terminal constraints (``terminal=True``) take x alone; pass it to
    ``symbolic_problem(..., constraints=[...])`` or to ``Problem(constraints=...)``."""
    from .constraints import FunctionConstraint

    x = _symbol("x", x)
    symbols = [("x", x)] + ([] if u is None else [("u", _symbol("u", u))])
    if terminal and u is not None:
        raise ValueError("u: a terminal constraint binds x_N alone; give u=None")
    if isinstance(expression, (ca.SX, ca.MX)):
        rows = expression.numel()
    else:
        rows = int(np.size(expression))
    expression = _expression("expression", expression, rows, symbols)
    inputs = [s for _, s in symbols]
    wrt = [x] + ([u] if u is not None else [])
    function = _as_sx(ca.Function("constraint", inputs, [ca.densify(expression)]))
    value_of = _Evaluator(function)
    jacobians_of = _Evaluator(_as_sx(ca.Function("constraint_jacobians", inputs,
                                                 [ca.densify(ca.jacobian(expression, v)) for v in wrt])))
    nx = x.numel()
    shapes = [(rows, v.numel()) for v in wrt]

    def values(state, control):
        return value_of(state, *([] if u is None else [control]))[0].copy()

    def jacobians(state, control):
        out = jacobians_of(state, *([] if u is None else [control]))
        mats = [m.reshape(shape, order="F").copy() for m, shape in zip(out, shapes)]
        return mats[0], (mats[1] if u is not None else None)

    constraint = FunctionConstraint(values, jacobians, rows, nx, kind=kind, terminal=terminal, nodes=nodes,
                                    uses_control=u is not None, name=name)
    constraint.casadi_function = function   # (x[, u]) -> values, for the exact NLP (rs_ocp.solvers.exact_nlp)
    return constraint


def symbolic_problem(name: str, x, u, *, step=None, ode=None, integrator: str = "rk4", dt: float,
                     horizon: int, x0, running, terminal, t=None, success: Callable | None = None,
                     success_description: str = "", u_lower=None, u_upper=None,
                     state_names: Sequence[str] | None = None, control_names: Sequence[str] | None = None,
                     defaults: SolverDefaults | None = None, params: dict | None = None,
                     constraints: Sequence = ()) -> Problem:
    """A Problem from CasADi symbols and expressions (see the module docstring).

    Parameters
    ----------
    x, u : casadi symbols (nx, 1) and (nu, 1).
    step : the next state: a function (x, u, dt) -> expression (nx entries), so that dt is given once, or an
        expression in x and u; or ``ode`` with ``integrator`` ("euler", "rk4") instead. A function that only
        works on numpy arrays runs as rs_ocp.dynamics.PythonDynamics (finite-difference Jacobians, with a
        warning).
    dt : the step length [s]; horizon: N, the number of controls (N + 1 states).
    x0 : the initial state (nx,).
    running : l(x, u[, t]): a scalar expression (exact Hessian), a Residual (Gauss-Newton Hessian) or a list
        of them (``t``: the node index symbol, for node-varying costs); terminal: l_N(x), the same way.
    success : success(xs (N+1, nx), us (N, nu)) -> bool (default: never, with a description saying so).
    u_lower, u_upper : control bounds (nu,), kept by both backends.
    state_names, control_names : labels of the plots and tables.
    defaults : the solver defaults; derived (rs_ocp.defaults.derive_defaults) when None.
    constraints : state, path and terminal constraints (symbolic_constraint, or any rs_ocp.constraints piece).
    """
    x, u = _symbol("x", x), _symbol("u", u)
    dt = real_number("dt", dt, minimum=0.0, strict=True)
    horizon = positive_int("horizon", horizon)
    if (step is None) == (ode is None):
        raise ValueError("give either step (the next state) or ode (xdot, with integrator), not both or neither")
    if ode is not None:
        dynamics = SymbolicDynamics.from_ode(x, u, ode, dt, integrator)
    elif callable(step):
        try:
            expression = step(x, u, dt)
        except Exception as exc:   # numpy code on numpy arrays only: the finite-difference fallback
            from .dynamics.numdiff import PythonDynamics

            expression = None
            why = f"{type(exc).__name__}: {exc}"
        if expression is not None:
            dynamics = SymbolicDynamics(x, u, expression)
        else:
            dynamics = PythonDynamics(lambda xv, uv: step(xv, uv, dt), x.size1(), u.size1(),
                                      why=f"{name}: the step cannot be called on CasADi symbols ({why})")
    else:
        dynamics = SymbolicDynamics(x, u, step)
    dynamics.dt = dt
    running_cost = SymbolicCost(x, u, running, t=t, name="running cost")
    terminal_cost = SymbolicCost(x, None, terminal, name="terminal cost", nu=u.size1())
    for label, names, size in (("state_names", state_names, x.size1()), ("control_names", control_names,
                                                                          u.size1())):
        if names is not None and len(names) != size:
            raise ValueError(f"{label} must name all {size} entries, got {len(names)}")
    problem = Problem(
        name=name, dynamics=dynamics, running_cost=running_cost, terminal_cost=terminal_cost,
        x0=as_finite_array("x0", x0, (x.size1(),)), horizon=horizon, dt=dt,
        success_fn=success or (lambda xs, us: False),
        success_description=success_description or ("no success criterion given" if success is None else ""),
        defaults=defaults, u_lower=u_lower, u_upper=u_upper, params=dict(params or {}),
        state_names=tuple(state_names) if state_names is not None else None,
        control_names=tuple(control_names) if control_names is not None else None,
        constraints=tuple(constraints))
    if defaults is None:
        from .defaults import derive_defaults

        problem.defaults = derive_defaults(problem)
    return problem
