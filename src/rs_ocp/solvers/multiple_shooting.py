"""Direct backend: multiple shooting in CasADi, solved by Ipopt, on the smoothed dynamics.

Sub-problem k of the schedule freezes one sample set Z (N, M, nu) drawn from numpy.random.default_rng((seed, k)),
so Ipopt sees a deterministic NLP:

    min_w  sum_t l_t(x_t, u_t) + l_N(x_N)   s.t.  difference(xbar_{t+1}, f_eps^Z(x_t, u_t)) - dx_{t+1} = 0

with x_t = integrate(xbar_t, dx_t) (states in the tangent chart around the warm-start trajectory xbar, so
free-flyer quaternions stay on their manifold), x_0 fixed, and w = (u_0, dx_1, u_1, ..., u_{N-1}, dx_N).
The defects of all nodes are ONE batched casadi.Callback whose block-sparse Jacobian is computed by the
Pinocchio step and the smoothing estimator, cached per iterate; the Hessian is the Gauss-Newton Hessian of
the cost (default) or Ipopt's limited-memory BFGS. The next sub-problem is warm-started from this one's
solution. Per-iteration records come from Ipopt's statistics: smoothed_cost is Ipopt's objective, qu_inf its
dual infeasibility, step its primal step length, reg its Hessian regularisation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..problem import Problem
from ..smoothing import SmoothedDynamics
from ._casadi_bridge import HessianCallback, VectorCallback, csc_pattern
from ._continuation import LevelOutcome

HESSIANS = ("gauss-newton", "limited-memory")

_STATUS = {
    "Solve_Succeeded": "converged",
    "Solved_To_Acceptable_Level": "converged",
    "Maximum_Iterations_Exceeded": "max_iter",
    "Maximum_CpuTime_Exceeded": "max_iter",
    "Maximum_WallTime_Exceeded": "max_iter",
    "Restoration_Failed": "stalled",
    "Search_Direction_Becomes_Too_Small": "stalled",
    "Error_In_Step_Computation": "stalled",
    "Infeasible_Problem_Detected": "stalled",
    "Invalid_Number_Detected": "diverged",
    "Diverging_Iterates": "diverged",
    "User_Requested_Stop": "stopped",
}


@dataclass(frozen=True)
class IpoptOptions:
    """hessian: "gauss-newton" (of the cost) or "limited-memory"; ipopt: extra Ipopt options by name
    (e.g. {"mu_strategy": "adaptive"}), applied last."""

    hessian: str = "gauss-newton"
    ipopt: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.hessian not in HESSIANS:
            raise ValueError(f"hessian must be one of {HESSIANS}, got {self.hessian!r}")
        if not isinstance(self.ipopt, dict):
            raise TypeError(f"ipopt must be a dict of Ipopt options, got {type(self.ipopt).__name__}")


class ShootingEvaluator:
    """The NLP's functions at w, computed by numpy / Pinocchio and cached per iterate (see module docstring)."""

    def __init__(self, problem: Problem, model: SmoothedDynamics, xbar: np.ndarray):
        self.problem, self.model, self.xbar = problem, model, xbar
        dyn = problem.dynamics
        self.N, self.ndx, self.nu = problem.horizon, dyn.ndx, dyn.nu
        self.block = self.nu + self.ndx
        self.n = self.N * self.block
        self.m = self.N * self.ndx
        self.calls = {"constraints": 0, "jacobian": 0, "cost": 0, "gradient": 0, "hessian": 0}
        self.jacobian_log: list[tuple[float, np.ndarray, int]] = []  # (time, us, evals) per Jacobian evaluation
        self._key = self._values = self._jac = None
        self._build_patterns()

    # -- layout ---------------------------------------------------------------------------------------------
    def u_index(self, t: int) -> int:
        return t * self.block

    def dx_index(self, t: int) -> int:
        return (t - 1) * self.block + self.nu

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(us (N, nu), dxs (N+1, ndx)) with dxs[0] = 0."""
        blocks = np.asarray(w).reshape(self.N, self.block)
        dxs = np.zeros((self.N + 1, self.ndx))
        dxs[1:] = blocks[:, self.nu:]
        return blocks[:, :self.nu].copy(), dxs

    def pack(self, us: np.ndarray, dxs: np.ndarray) -> np.ndarray:
        return np.hstack([us, dxs[1:]]).ravel()

    def states(self, w: np.ndarray) -> np.ndarray:
        """x_t = integrate(xbar_t, dx_t): (N+1, nx)."""
        _, dxs = self.unpack(w)
        state = self.problem.dynamics.state
        return np.array([self.problem.x0] + [state.integrate(self.xbar[t], dxs[t]) for t in range(1, self.N + 1)])

    def _build_patterns(self):
        rows, cols = [], []
        ndx, nu = self.ndx, self.nu
        for t in range(self.N):
            r0 = t * ndx
            blocks = [(self.u_index(t), nu)] + ([(self.dx_index(t), ndx)] if t > 0 else [])
            for c0, width in blocks:
                rr, cc = np.meshgrid(np.arange(r0, r0 + ndx), np.arange(c0, c0 + width), indexing="ij")
                rows.append(rr.ravel())
                cols.append(cc.ravel())
            rows.append(np.arange(r0, r0 + ndx))
            cols.append(self.dx_index(t + 1) + np.arange(ndx))
        self.jac_sparsity, self._jac_order = csc_pattern(np.concatenate(rows), np.concatenate(cols),
                                                         (self.m, self.n))
        hrows, hcols = [], []
        for start, size in self._hessian_blocks():
            i, j = np.triu_indices(size)
            hrows.append(start + i)
            hcols.append(start + j)
        self.hess_sparsity, self._hess_order = csc_pattern(np.concatenate(hrows), np.concatenate(hcols),
                                                           (self.n, self.n))

    def _hessian_blocks(self):
        yield self.u_index(0), self.nu
        for t in range(1, self.N):
            yield self.dx_index(t), self.ndx + self.nu
        yield self.dx_index(self.N), self.ndx

    # -- dynamics -------------------------------------------------------------------------------------------
    def _evaluate(self, w: np.ndarray, derivatives: bool):
        key = w.tobytes()
        if key == self._key and (self._jac is not None or not derivatives):
            return
        state = self.problem.dynamics.state
        us, dxs = self.unpack(w)
        xs = self.states(w)
        est = self.model.evaluate(xs[:-1], us, derivatives)
        defects = np.array([state.difference(self.xbar[t + 1], est.x_next[t]) for t in range(self.N)]) - dxs[1:]
        self._key, self._values = key, defects.ravel()
        self._jac = None
        if derivatives:
            values = []
            for t in range(self.N):
                dd = state.difference_jacobian(self.xbar[t + 1], est.x_next[t])
                values.append((dd @ est.fu[t]).ravel())
                if t > 0:
                    values.append((dd @ est.fx[t] @ state.integrate_jacobian(self.xbar[t], dxs[t])).ravel())
                values.append(-np.ones(self.ndx))
            self._jac = np.concatenate(values)[self._jac_order]
            self.jacobian_log.append((time.perf_counter(), us, self.model.dynamics_evals))

    def constraints(self, w):
        self.calls["constraints"] += 1
        self._evaluate(w, derivatives=False)
        return self._values

    def constraints_jacobian(self, w):
        self.calls["jacobian"] += 1
        self._evaluate(w, derivatives=True)
        return self._jac

    # -- cost -----------------------------------------------------------------------------------------------
    def _cost_terms(self, w):
        us, dxs = self.unpack(w)
        xs = self.states(w)
        state = self.problem.dynamics.state
        jint = [None] + [state.integrate_jacobian(self.xbar[t], dxs[t]) for t in range(1, self.N + 1)]
        return us, xs, jint

    def cost(self, w):
        self.calls["cost"] += 1
        us, _, _ = self._cost_terms(w)
        return np.array([self.problem.cost(self.states(w), us)])

    def cost_gradient(self, w):
        self.calls["gradient"] += 1
        us, xs, jint = self._cost_terms(w)
        d = self.problem.cost_derivatives(xs, us)
        grad = np.zeros(self.n)
        for t in range(self.N):
            grad[self.u_index(t):self.u_index(t) + self.nu] = d.lu[t]
        for t in range(1, self.N + 1):
            grad[self.dx_index(t):self.dx_index(t) + self.ndx] += jint[t].T @ d.lx[t]
        return grad

    def cost_hessian(self, w):
        """Nonzeros of the upper-triangular Gauss-Newton Hessian of the cost, CasADi order."""
        self.calls["hessian"] += 1
        us, xs, jint = self._cost_terms(w)
        d = self.problem.cost_derivatives(xs, us)
        values = [d.luu[0][np.triu_indices(self.nu)]]
        for t in range(1, self.N):
            j = jint[t]
            h = np.block([[j.T @ d.lxx[t] @ j, j.T @ d.lux[t].T], [d.lux[t] @ j, d.luu[t]]])
            values.append(h[np.triu_indices(self.ndx + self.nu)])
        h = jint[self.N].T @ d.lxx[self.N] @ jint[self.N]
        values.append(h[np.triu_indices(self.ndx)])
        return np.concatenate(values)[self._hess_order]


class IpoptSolver:
    """Solves the sub-problems of a schedule by multiple shooting and Ipopt; see the module docstring. Its
    NLP is deterministic: the smoothed dynamics of a sub-problem keep one frozen sample set."""

    resample = "sub-problem"

    def __init__(self, problem: Problem, options: IpoptOptions | None = None):
        self.problem = problem
        self.options = options or IpoptOptions()
        self.xbar: np.ndarray | None = None
        self.max_gap = float("nan")
        self.last_evaluator: ShootingEvaluator | None = None

    def _warm_start(self, model: SmoothedDynamics, us) -> np.ndarray:
        p = self.problem
        xs, _ = model.rollout(p.x0, us, derivatives=False)
        return xs if np.all(np.isfinite(xs)) else np.repeat(p.x0[None], p.horizon + 1, axis=0)

    def build(self, evaluator: ShootingEvaluator, alpha: float, budget: int):
        """The casadi nlpsol for one sub-problem and the callbacks it holds."""
        ev = evaluator
        g = VectorCallback("defects", ev, ev.m, ev.constraints, ev.constraints_jacobian, ev.jac_sparsity)
        dense_grad = ca.Sparsity.dense(1, ev.n)
        f = VectorCallback("cost", ev, 1, ev.cost, ev.cost_gradient, dense_grad)
        w = ca.MX.sym("w", ev.n)
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": int(budget),
                "ipopt.tol": float(alpha), "ipopt.acceptable_tol": 10.0 * float(alpha), "ipopt.acceptable_iter": 5}
        callbacks = [g, f]
        if self.options.hessian == "gauss-newton":
            hess = HessianCallback("hess_gn", ev, ev.m)
            callbacks.append(hess)
            opts["hess_lag"] = hess
        else:
            opts["ipopt.hessian_approximation"] = "limited-memory"
        opts.update({f"ipopt.{k}": v for k, v in self.options.ipopt.items()})
        solver = ca.nlpsol("rs_ocp_shooting", "ipopt", {"x": w, "f": f(w), "g": g(w)}, opts)
        return solver, callbacks

    def solve_level(self, level, model: SmoothedDynamics, alpha, us, budget, min_iter, log) -> LevelOutcome:
        p = self.problem
        eps = model.eps
        xbar = self.xbar if self.xbar is not None else self._warm_start(model, us)
        ev = ShootingEvaluator(p, model, xbar)
        self.last_evaluator = ev
        solver, _callbacks = self.build(ev, alpha, budget)
        lbx, ubx = -np.inf * np.ones(ev.n), np.inf * np.ones(ev.n)
        if p.u_lower is not None or p.u_upper is not None:
            for t in range(p.horizon):
                i = ev.u_index(t)
                if p.u_lower is not None:
                    lbx[i:i + p.nu] = p.u_lower
                if p.u_upper is not None:
                    ubx[i:i + p.nu] = p.u_upper
        w0 = ev.pack(np.clip(us, lbx[:p.nu], ubx[:p.nu]), np.zeros((p.horizon + 1, ev.ndx)))
        sol = solver(x0=w0, lbg=0.0, ubg=0.0, lbx=lbx, ubx=ubx)
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        status = _STATUS.get(stats.get("return_status", ""), "solver_error")
        message = f"sub-problem {level} (eps={eps:.3g}): Ipopt {stats.get('return_status', '?')}"
        us_new = ev.unpack(w)[0]
        if not (np.all(np.isfinite(w)) and np.isfinite(p.true_cost(us_new))):
            # the iterate blew up on the true dynamics: keep the last iterate that did not
            status, us_new = "diverged", self._last_finite(ev, us)
            message += ("; its controls make the true rollout non-finite: the last iterate with a finite rollout "
                        "(or the sub-problem's start) is returned")
            w = ev.pack(us_new, np.zeros((p.horizon + 1, ev.ndx)))
            ev.xbar = p.rollout(us_new)
        self.xbar = ev.states(w)
        self.max_gap = float(np.max(np.abs(ev.constraints(w)))) if ev.m else 0.0
        stop = self._log_iterations(stats, ev, level, eps, alpha, log)
        if stop:
            return LevelOutcome(us_new, "stopped", message)
        return LevelOutcome(us_new, status, message)

    def _last_finite(self, ev: ShootingEvaluator, fallback: np.ndarray) -> np.ndarray:
        """The controls of the latest logged iterate whose true rollout is finite (else ``fallback``)."""
        p = self.problem
        for _, us_k, _ in reversed(ev.jacobian_log):
            if np.isfinite(p.true_cost(us_k)):
                return us_k
        return fallback

    def _log_iterations(self, stats, ev: ShootingEvaluator, level, eps, alpha, log) -> bool:
        it = stats.get("iterations", {})
        objs = list(it.get("obj", []))
        p = self.problem
        stop = False
        for k in range(1, len(objs)):
            fields = dict(level=level, eps=eps, alpha=alpha, smoothed_cost=float(objs[k]), true_cost=float("nan"),
                          qu_inf=float(it["inf_du"][k]), step=float(it["alpha_pr"][k]),
                          reg=float(it["regularization_size"][k]))
            if ev.jacobian_log:   # the k-th Jacobian evaluation is at iterate k
                at, us_k, evals = ev.jacobian_log[min(k, len(ev.jacobian_log) - 1)]
                fields.update(true_cost=p.true_cost(us_k), at=at, model_evals=evals)
            stop = log(fields) or stop
        return stop
