"""Direct backend: multiple shooting in CasADi, solved by Ipopt, on the smoothed dynamics.

Sub-problem k of the schedule freezes one sample set Z (N, M, nu) drawn from numpy.random.default_rng((seed, k)),
so Ipopt sees a deterministic NLP:

    min_w  sum_t l_t(x_t, u_t) + l_N(x_N)   s.t.  difference(xbar_{t+1}, f_eps^Z(x_t, u_t)) - dx_{t+1} = 0

with x_t = integrate(xbar_t, dx_t) (states in the tangent chart around the warm-start trajectory xbar, so
free-flyer quaternions stay on their manifold), x_0 fixed, and w = (u_0, dx_1, u_1, ..., u_{N-1}, dx_N).
The problem's constraints (rs_ocp.constraints) are rows of the NLP after the defects, on the shooting states
x_t and controls u_t of the nodes they bind (g <= 0, h = 0), with exact Jacobians and their curvature left
out of the Gauss-Newton Hessian; their multipliers, those of the dynamics and of the control bounds are
returned (Result.sensitivities) and can start a later solve (init=result: states, controls, multipliers).
The defects of all nodes are ONE batched casadi.Callback whose block-sparse Jacobian is computed by the
Pinocchio step and the smoothing estimator, cached per iterate; the Hessian is the Gauss-Newton Hessian of the
cost (default), that plus a damped BFGS block per node for the dynamics' curvature ("block-bfgs", the
partitioned updates of multiple shooting), or Ipopt's limited-memory BFGS. Ipopt stops only where the largest
gap is below feasibility_tol (1e-8). The next sub-problem is warm-started from this one's solution; the
schedule's last sub-problem gets the rest of the iteration budget (finish_last), so that the returned iterate
is a converged, feasible one wherever the budget allows. Every iteration is logged as it ends, from Ipopt's
iteration callback and statistics: smoothed_cost is Ipopt's objective, qu_inf its dual infeasibility, step its
primal step length, reg its Hessian regularisation, true_cost the iterate's controls rolled out on the true
dynamics; a callback that returns True stops Ipopt within that iteration. Ipopt may stop at its first iterate
(zero controls are stationary on average on a symmetric problem): a sub-problem's warm-up (min_iter) is then
taken with Ipopt's tolerances out of reach before it resumes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..problem import Problem
from ..smoothing import SmoothedDynamics
from ._casadi_bridge import HessianCallback, IterationCallback, VectorCallback, csc_pattern
from ._continuation import LevelOutcome
from .exact_nlp import ExactGraph, exact_unsupported, parameters

HESSIANS = ("gauss-newton", "limited-memory", "block-bfgs", "exact")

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
    """hessian: "gauss-newton" (of the cost, the dynamics' curvature dropped), "block-bfgs" (that plus one damped
    BFGS block per node for the dynamics' curvature, see ShootingEvaluator.curvature_update),
    "limited-memory" (Ipopt's L-BFGS of the whole Lagrangian) or "exact" (a problem from rs_ocp.symbolic only:
    the whole NLP as one CasADi graph with the exact Hessian of the Lagrangian, rs_ocp.solvers.exact_nlp);
    feasibility_tol: the largest shooting gap (units of the states' tangent space) at which Ipopt may stop, also
    at its "acceptable" level; ipopt: extra Ipopt options by name (e.g. {"mu_strategy": "adaptive"}), applied
    last; codegen (with hessian "exact"): the NLP compiled to C once and cached (rs_ocp.solvers.exact_nlp)."""

    hessian: str = "gauss-newton"
    feasibility_tol: float = 1e-8
    ipopt: dict = field(default_factory=dict)
    codegen: bool = False

    def __post_init__(self):
        if self.hessian not in HESSIANS:
            raise ValueError(f"hessian must be one of {HESSIANS}, got {self.hessian!r}")
        if isinstance(self.feasibility_tol, bool) or not (isinstance(self.feasibility_tol, (int, float))
                                                          and self.feasibility_tol > 0):
            raise ValueError(f"feasibility_tol must be a positive number, got {self.feasibility_tol!r}")
        if not isinstance(self.ipopt, dict):
            raise TypeError(f"ipopt must be a dict of Ipopt options, got {type(self.ipopt).__name__}")
        if not isinstance(self.codegen, bool):
            raise TypeError(f"codegen must be True or False, got {type(self.codegen).__name__}")
        if self.codegen and self.hessian != "exact":
            raise ValueError(f"codegen=True compiles the exact NLP graph: give hessian='exact' (got "
                             f"{self.hessian!r}, whose NLP is evaluated by callbacks)")


class ShootingEvaluator:
    """The NLP's functions at w, computed by numpy / Pinocchio and cached per iterate (see module docstring)."""

    def __init__(self, problem: Problem, model: SmoothedDynamics, xbar: np.ndarray):
        self.problem, self.model = problem, model
        self.xbar = xbar
        dyn = problem.dynamics
        self.N, self.ndx, self.nu = problem.horizon, dyn.ndx, dyn.nu
        self.block = self.nu + self.ndx
        self.n = self.N * self.block
        self.m_dynamics = self.N * self.ndx
        self.constraint_rows = []   # (constraint index, constraint, node t, first row) of the rows after the defects
        row = self.m_dynamics
        for k, c in enumerate(problem.constraints):
            for t in c.bound_nodes(self.N):
                self.constraint_rows.append((k, c, t, row))
                row += c.dim
        self.m = row
        self.lbg, self.ubg = np.zeros(self.m), np.zeros(self.m)
        for k, c, t, r in self.constraint_rows:
            if c.kind == "inequality":
                self.lbg[r:r + c.dim] = -np.inf
        self.calls = {"constraints": 0, "jacobian": 0, "cost": 0, "gradient": 0, "hessian": 0}
        self.curvature: list[np.ndarray] | None = None   # per Hessian block (hessian "block-bfgs"), else None
        self._curvature_point = None   # (w, J(w)) of the latest update
        self._build_patterns()

    @property
    def xbar(self) -> np.ndarray:
        """The chart's trajectory (N+1, nx): x_t = integrate(xbar_t, dx_t)."""
        return self._xbar

    @xbar.setter
    def xbar(self, xbar: np.ndarray) -> None:
        self._xbar = xbar
        self._key = self._values = self._jac = None   # what was evaluated in the old chart
        self._chart_key, self._chart, self._jint = None, None, None

    def _at(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(us (N, nu), dxs (N+1, ndx), xs (N+1, nx)) at the iterate w, kept for the next call at the same w:
        Ipopt asks for the cost, its gradient, its Hessian, the constraints and their Jacobian at an iterate,
        and each needs its states."""
        key = np.asarray(w).tobytes()
        if key != self._chart_key:
            us, dxs = self.unpack(w)
            state = self.problem.dynamics.state
            xs = np.array([self.problem.x0] + [state.integrate(self.xbar[t], dxs[t]) for t in range(1, self.N + 1)])
            self._chart_key, self._chart, self._jint = key, (us, dxs, xs), None
        return self._chart

    def _chart_jacobians(self, w: np.ndarray) -> list:
        """[None] + the N Jacobians d x_t / d dx_t (nx tangent, ndx) at the iterate w, kept as ``_at`` keeps."""
        _, dxs, _ = self._at(w)
        if self._jint is None:
            state = self.problem.dynamics.state
            self._jint = [None] + [state.integrate_jacobian(self.xbar[t], dxs[t]) for t in range(1, self.N + 1)]
        return self._jint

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
        return self._at(w)[2].copy()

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
        for k, c, t, r0 in self.constraint_rows:
            for c0, width in self._constraint_blocks(c, t):
                rr, cc = np.meshgrid(np.arange(r0, r0 + c.dim), np.arange(c0, c0 + width), indexing="ij")
                rows.append(rr.ravel())
                cols.append(cc.ravel())
        self.jac_sparsity, self._jac_order = csc_pattern(np.concatenate(rows), np.concatenate(cols),
                                                         (self.m, self.n))
        self._jac_csc = (np.array(self.jac_sparsity.row()), np.array(self.jac_sparsity.colind()))
        hrows, hcols = [], []
        for start, size in self._hessian_blocks():
            i, j = np.triu_indices(size)
            hrows.append(start + i)
            hcols.append(start + j)
        self.hess_sparsity, self._hess_order = csc_pattern(np.concatenate(hrows), np.concatenate(hcols),
                                                           (self.n, self.n))

    def _constraint_blocks(self, c, t: int) -> list[tuple[int, int]]:
        """The (first column, width) of the variables a constraint's rows at node t depend on: u_t where it
        uses the control, dx_t for t >= 1."""
        blocks = [(self.u_index(t), self.nu)] if c.uses_control and t < self.N else []
        return blocks + ([(self.dx_index(t), self.ndx)] if t > 0 else [])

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
        us, dxs, xs = self._at(w)
        est = self.model.evaluate(xs[:-1], us, derivatives)
        defects = np.array([state.difference(self.xbar[t + 1], est.x_next[t]) for t in range(self.N)]) - dxs[1:]
        rows = [c.value(xs[t], us[t] if t < self.N else None) for _, c, t, _ in self.constraint_rows]
        self._key, self._values = key, np.concatenate([defects.ravel()] + rows)
        self._jac = None
        if derivatives:
            jint = self._chart_jacobians(w)
            values = []
            for t in range(self.N):
                dd = state.difference_jacobian(self.xbar[t + 1], est.x_next[t])
                values.append((dd @ est.fu[t]).ravel())
                if t > 0:
                    values.append((dd @ est.fx[t] @ jint[t]).ravel())
                values.append(-np.ones(self.ndx))
            for _, c, t, _ in self.constraint_rows:   # in the order of _constraint_blocks: u_t, then dx_t
                gx, gu = c.jacobians(xs[t], us[t] if t < self.N else None)
                if c.uses_control and t < self.N:
                    values.append(gu.ravel())
                if t > 0:
                    values.append((gx @ jint[t]).ravel())
            self._jac = np.concatenate(values)[self._jac_order]

    def solver_arguments(self) -> dict:
        """Extra arguments of the nlpsol call (the exact NLP's parameters)."""
        return {}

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
        us, _, xs = self._at(w)
        return us, xs, self._chart_jacobians(w)

    def cost(self, w):
        self.calls["cost"] += 1
        us, _, xs = self._at(w)
        return np.array([self.problem.cost(xs, us)])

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

    def _cost_hessian_blocks(self, w) -> list[np.ndarray]:
        """The Gauss-Newton Hessian of the cost, one dense block per Hessian block (see _hessian_blocks)."""
        self.calls["hessian"] += 1
        us, xs, jint = self._cost_terms(w)
        d = self.problem.cost_derivatives(xs, us)
        blocks = [d.luu[0]]
        ndx = self.ndx
        for t in range(1, self.N):
            j = jint[t]
            block = np.empty((ndx + self.nu, ndx + self.nu))
            block[:ndx, :ndx] = j.T @ d.lxx[t] @ j
            block[:ndx, ndx:] = j.T @ d.lux[t].T
            block[ndx:, :ndx] = d.lux[t] @ j
            block[ndx:, ndx:] = d.luu[t]
            blocks.append(block)
        blocks.append(jint[self.N].T @ d.lxx[self.N] @ jint[self.N])
        return blocks

    def _hessian_values(self, blocks) -> np.ndarray:
        upper = {n: np.triu_indices(n) for n in {len(b) for b in blocks}}   # three block sizes in all
        return np.concatenate([b[upper[len(b)]] for b in blocks])[self._hess_order]

    def cost_hessian(self, w):
        """Nonzeros of the upper-triangular Gauss-Newton Hessian of the cost, CasADi order."""
        return self._hessian_values(self._cost_hessian_blocks(w))

    def lagrangian_hessian(self, w, lam_f: float, lam_g: np.ndarray) -> np.ndarray:
        """Nonzeros (CasADi order) of lam_f H_GN(w), plus B, the block BFGS approximation of the defects'
        curvature sum_t lam_g,t d2 g_t (one block per node, see curvature_update), with hessian "block-bfgs"."""
        blocks = [lam_f * b for b in self._cost_hessian_blocks(w)]
        if self.curvature is not None:
            self.curvature_update(w, lam_g)
            blocks = [b + c for b, c in zip(blocks, self.curvature)]
        return self._hessian_values(blocks)

    def curvature_update(self, w, lam_g):
        """One damped BFGS update (Powell) per Hessian block of the defects' curvature, from the step
        s = w - w_prev and the change of the constraints' part of the Lagrangian gradient,
        y = (J(w) - J(w_prev))^T lam_g, on that block: the partitioned quasi-Newton updates of multiple shooting
        (Bock & Plitt 1984). Each block starts at zero (the first Hessian is the Gauss-Newton one), takes
        y y^T / s^T y while it is zero along s, and stays positive semi-definite."""
        self._evaluate(w, derivatives=True)
        jac = self._jacobian_matrix()
        if self._curvature_point is not None and not np.array_equal(w, self._curvature_point[0]):
            w_prev, jac_prev = self._curvature_point
            y_all, s_all = (jac - jac_prev).T @ lam_g, w - w_prev
            for k, (start, size) in enumerate(self._hessian_blocks()):
                s_k, y_k, b_k = s_all[start:start + size], y_all[start:start + size], self.curvature[k]
                bs = b_k @ s_k
                sbs, sy = s_k @ bs, s_k @ y_k
                if not (np.isfinite(sbs) and np.isfinite(sy)):
                    continue
                if sbs > 1e-12 * (s_k @ s_k):
                    theta = 1.0 if sy >= 0.2 * sbs else 0.8 * sbs / (sbs - sy)
                    r = theta * y_k + (1.0 - theta) * bs
                    self.curvature[k] = b_k - np.outer(bs, bs) / sbs + np.outer(r, r) / (s_k @ r)
                elif sy > 1e-12 * np.linalg.norm(s_k) * np.linalg.norm(y_k):
                    self.curvature[k] = b_k + np.outer(y_k, y_k) / sy
        self._curvature_point = (np.array(w, copy=True), jac)

    def _jacobian_matrix(self) -> sp.csc_matrix:
        """The defects' Jacobian at the cached iterate, (m, n) sparse."""
        return sp.csc_matrix((self._jac, *self._jac_csc), shape=(self.m, self.n))

    def track_curvature(self):
        """Start the block BFGS approximation of the defects' curvature (hessian "block-bfgs"): zero blocks."""
        self.curvature = [np.zeros((size, size)) for _, size in self._hessian_blocks()]
        self._curvature_point = None


class ExactEvaluator(ShootingEvaluator):
    """The layout of ShootingEvaluator over the exact graph of a symbolic problem (rs_ocp.solvers.exact_nlp):
    the NLP itself is ``graph.nlp``, evaluated by CasADi; this evaluator gives its parameters and its
    constraint values at an iterate."""

    def __init__(self, problem: Problem, model: SmoothedDynamics, xbar: np.ndarray, graphs: dict[int, ExactGraph]):
        super().__init__(problem, model, xbar)
        samples = model.node_samples(slice(0, 1))[0].shape[1]
        if samples not in graphs:   # graphs: the solver's cache, one graph per sample count
            graphs[samples] = ExactGraph(problem, samples, self.constraint_rows)
        self.graph, self.params = graphs[samples], parameters(model, xbar, problem.horizon)

    def _build_patterns(self):   # the graph has its own sparsity: the callbacks' patterns are not needed
        pass

    def solver_arguments(self) -> dict:
        return {"p": self.params}

    def constraints(self, w):
        self.calls["constraints"] += 1
        return np.asarray(self.graph.constraints(w, self.params)).ravel()


class IpoptSolver:
    """Solves the sub-problems of a schedule by multiple shooting and Ipopt; see the module docstring. Its
    NLP is deterministic: the smoothed dynamics of a sub-problem keep one frozen sample set."""

    resample = "sub-problem"
    finish_last = True   # the schedule's last sub-problem gets the rest of the iteration budget

    def __init__(self, problem: Problem, options: IpoptOptions | None = None, estimator: str = "first-order"):
        self.problem = problem
        self.options = options or IpoptOptions()
        self.true_evaluation = problem.true_evaluation   # the continuation's remembering one, during a solve
        self._graphs: dict[int, ExactGraph] = {}   # hessian "exact": the NLP graph per sample count M
        if self.options.hessian == "exact":
            reason = exact_unsupported(problem, estimator)
            if reason:
                raise ValueError(f"hessian='exact': {reason}; use another hessian for this problem")
        self.xbar: np.ndarray | None = None
        self.max_gap = float("nan")
        self.sensitivities: dict = {}   # the latest sub-problem's multipliers (Result.sensitivities)
        self._duals: tuple[np.ndarray, np.ndarray] | None = None   # (lam_g, lam_x) to start the next solve from
        self.last_evaluator: ShootingEvaluator | None = None   # the latest sub-problem's, for inspection

    def warm_start(self, sensitivities: dict, xs: np.ndarray | None = None) -> None:
        """Start the first sub-problem from states xs (N+1, nx) (the shooting states; None: the rollout of the
        initial controls) and from an earlier Result's multipliers where it has them (those it lacks start at
        zero): Ipopt's warm_start_init_point."""
        if xs is not None:
            self.xbar = np.array(xs, float)
        p, ndx, nu = self.problem, self.problem.dynamics.ndx, self.problem.nu
        shapes = {"lam_dynamics": (p.horizon, ndx), "lam_controls": (p.horizon, nu)}   # lam_g in row order
        shapes.update({f"lam_constraint_{k}": (len(c.bound_nodes(p.horizon)), c.dim)
                       for k, c in enumerate(p.constraints)})
        parts = {}
        for key, shape in shapes.items():
            value = sensitivities.get(key)
            if value is not None and np.shape(value) != shape:
                raise ValueError(f"init: the Result's {key} has shape {np.shape(value)}, this problem's is {shape}")
            parts[key] = np.zeros(shape) if value is None else np.asarray(value, float)
        if not any(key in sensitivities for key in shapes):
            self._duals = None
            return
        lam_x = np.zeros((p.horizon, nu + ndx))
        lam_x[:, :nu] = parts.pop("lam_controls")
        self._duals = (np.concatenate([v.ravel() for v in parts.values()]), lam_x.ravel())

    def _multipliers(self, ev: "ShootingEvaluator", lam_g: np.ndarray, lam_x: np.ndarray) -> dict:
        """The NLP's multipliers as Result.sensitivities arrays (see rs_ocp.result.Result)."""
        p = self.problem
        out = {"lam_dynamics": lam_g[:ev.m_dynamics].reshape(p.horizon, ev.ndx),
               "lam_controls": lam_x.reshape(p.horizon, ev.block)[:, :p.nu].copy()}
        for k, c in enumerate(p.constraints):
            rows = [lam_g[r:r + c.dim] for kk, _, _, r in ev.constraint_rows if kk == k]
            out[f"lam_constraint_{k}"] = np.array(rows).reshape(len(rows), c.dim)
        return out

    def _warm_start(self, model: SmoothedDynamics, us) -> np.ndarray:
        p = self.problem
        xs, _ = model.rollout(p.x0, us, derivatives=False)
        return xs if np.all(np.isfinite(xs)) else np.repeat(p.x0[None], p.horizon + 1, axis=0)

    def build(self, evaluator: ShootingEvaluator, alpha: float, budget: int, on_iteration, forced: bool = False,
              warm: bool = False):
        """The casadi nlpsol for one sub-problem and the callbacks it holds; on_iteration(w) is called after
        every iteration (True stops Ipopt). ``forced``: Ipopt's tolerances out of reach, so that it takes all
        ``budget`` iterations (the warm-up); ``warm``: Ipopt starts from the multipliers it is given."""
        ev = evaluator
        iteration = IterationCallback("iteration", ev.n, ev.m, on_iteration)
        tol = 1e-300 if forced else float(alpha)
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": int(budget),
                "ipopt.tol": tol, "ipopt.acceptable_tol": 10.0 * tol, "ipopt.acceptable_iter": 0 if forced else 5,
                "ipopt.constr_viol_tol": self.options.feasibility_tol,
                "ipopt.acceptable_constr_viol_tol": self.options.feasibility_tol, "iteration_callback": iteration}
        if warm:
            opts["ipopt.warm_start_init_point"] = "yes"
        if forced:
            opts.update({"ipopt.constr_viol_tol": tol, "ipopt.dual_inf_tol": tol, "ipopt.compl_inf_tol": tol})
        if isinstance(ev, ExactEvaluator):   # one CasADi graph: exact derivatives, Ipopt's default Hessian
            opts.update({f"ipopt.{k}": v for k, v in self.options.ipopt.items()})
            nlp = ev.graph.library() if self.options.codegen else ev.graph.nlp
            return ca.nlpsol("rs_ocp_exact_shooting", "ipopt", nlp, opts), [iteration]
        g = VectorCallback("defects", ev, ev.m, ev.constraints, ev.constraints_jacobian, ev.jac_sparsity)
        f = VectorCallback("cost", ev, 1, ev.cost, ev.cost_gradient, ca.Sparsity.dense(1, ev.n))
        w = ca.MX.sym("w", ev.n)
        callbacks = [g, f, iteration]
        if self.options.hessian in ("gauss-newton", "block-bfgs"):
            hess = HessianCallback("hess_gn", ev, ev.m)
            callbacks.append(hess)
            opts["hess_lag"] = hess
        else:
            opts["ipopt.hessian_approximation"] = "limited-memory"
        opts.update({f"ipopt.{k}": v for k, v in self.options.ipopt.items()})
        solver = ca.nlpsol("rs_ocp_shooting", "ipopt", {"x": w, "f": f(w), "g": g(w)}, opts)
        return solver, callbacks

    def solve_level(self, level, model: SmoothedDynamics, alpha, us, budget, min_iter, log) -> LevelOutcome:
        """One sub-problem: Ipopt from the warm start; if it stops (converged) before ``min_iter`` iterations,
        it is made to take the rest of them with its tolerances out of reach, then resumes to alpha."""
        p = self.problem
        eps = model.eps
        xbar = self.xbar if self.xbar is not None else self._warm_start(model, us)
        if self.options.hessian == "exact":
            ev = self.last_evaluator = ExactEvaluator(p, model, xbar, self._graphs)
        else:
            ev = self.last_evaluator = ShootingEvaluator(p, model, xbar)
        if self.options.hessian == "block-bfgs":
            ev.track_curvature()
        lbx, ubx = -np.inf * np.ones(ev.n), np.inf * np.ones(ev.n)
        for t in range(p.horizon):
            i = ev.u_index(t)
            if p.u_lower is not None:
                lbx[i:i + p.nu] = p.u_lower
            if p.u_upper is not None:
                ubx[i:i + p.nu] = p.u_upper
        run = _Run(self, ev, level, eps, alpha, log)
        run.init_duals, self._duals = self._duals, None   # an init's multipliers start the first solve only
        w = ev.pack(np.clip(us, lbx[:p.nu], ubx[:p.nu]), np.zeros((p.horizon + 1, ev.ndx)))
        w, status_text = run.solve(w, lbx, ubx, budget)
        if status_text in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and run.iterations < min(min_iter, budget):
            w, _ = run.solve(w, lbx, ubx, min(min_iter, budget) - run.iterations, forced=True)
            if not run.stopped and run.iterations < budget:
                w, status_text = run.solve(w, lbx, ubx, budget - run.iterations)
        status = "stopped" if run.stopped else _STATUS.get(status_text, "solver_error")
        message = f"sub-problem {level} (eps={eps:.3g}): Ipopt {status_text}"
        us_new = ev.unpack(w)[0]
        if not (np.all(np.isfinite(w)) and np.isfinite(p.true_cost(us_new))):
            # the iterate blew up on the true dynamics: keep the last iterate that did not
            status = "diverged"
            us_new = run.last_finite if run.last_finite is not None else us
            message += ("; its controls make the true rollout non-finite: the last iterate with a finite rollout "
                        "(or the sub-problem's start) is returned")
            w = ev.pack(us_new, np.zeros((p.horizon + 1, ev.ndx)))
            ev.xbar = p.rollout(us_new)
        self.xbar = ev.states(w)
        self.max_gap = float(np.max(np.abs(ev.constraints(w)[:ev.m_dynamics]))) if ev.m_dynamics else 0.0
        if run.duals is not None and status != "diverged":
            self.sensitivities = self._multipliers(ev, *run.duals)
        return LevelOutcome(us_new, status, message, best=run.best)


class _Run:
    """The Ipopt solves of one sub-problem (a warm-up is a solve of its own): their iterations, logged live
    from Ipopt's iteration callback (one record per iteration, with the true cost of the iterate), the last
    iterate whose true rollout is finite, the one of lowest true cost, and whether the user's callback asked to
    stop."""

    def __init__(self, solver: IpoptSolver, ev: ShootingEvaluator, level: int, eps: float, alpha: float, log):
        self.solver, self.ev, self.log = solver, ev, log
        self.fields = dict(level=level, eps=eps, alpha=alpha)
        self.iterations, self.stopped, self.last_finite = 0, False, None
        self.best: tuple[float, float, np.ndarray] | None = None   # the best true iterate (Problem.rank):
        #                                                             (cost, max violation, us)
        self.duals: tuple[np.ndarray, np.ndarray] | None = None   # (lam_g, lam_x) of the latest solve
        self.init_duals: tuple[np.ndarray, np.ndarray] | None = None   # to start the first solve from
        self._nlp = None
        self._calls = 0

    def solve(self, w0, lbx, ubx, budget: int, forced: bool = False):
        """Ipopt from w0 for at most ``budget`` iterations: (w, Ipopt's return status)."""
        self._calls = 0
        start, self.init_duals = self.init_duals, None
        self._nlp, _keep = self.solver.build(self.ev, self.fields["alpha"], budget, self.on_iteration, forced,
                                             warm=start is not None)
        args = dict(x0=w0, lbg=self.ev.lbg, ubg=self.ev.ubg, lbx=lbx, ubx=ubx, **self.ev.solver_arguments())
        if start is not None:
            args.update(lam_g0=start[0], lam_x0=start[1])
        sol = self._nlp(**args)
        self.duals = (np.asarray(sol["lam_g"]).ravel(), np.asarray(sol["lam_x"]).ravel())
        return np.asarray(sol["x"]).ravel(), self._nlp.stats().get("return_status", "?")

    def on_iteration(self, w) -> bool:
        self._calls += 1
        if self._calls == 1:   # the starting point, iteration 0
            return False
        it = self._nlp.stats()["iterations"]
        us = self.ev.unpack(w)[0]
        p = self.solver.problem
        xs, true_cost, violation = self.solver.true_evaluation(us)
        if np.isfinite(true_cost):
            self.last_finite = us
            if self.best is None or p.rank(true_cost, violation) < p.rank(*self.best[:2]):
                self.best = (float(true_cost), float(violation), us)
        self.iterations += 1
        stop = self.log(dict(self.fields, smoothed_cost=float(it["obj"][-1]), true_cost=true_cost,
                             qu_inf=float(it["inf_du"][-1]), step=float(it["alpha_pr"][-1]),
                             reg=float(it["regularization_size"][-1]), violation=violation), us, xs)
        self.stopped = self.stopped or stop
        return stop
