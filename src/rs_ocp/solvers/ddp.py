"""DDP backend: Gauss-Newton DDP on the smoothed dynamics (randomized DDP, Algorithm 1 of the paper).

One iteration: the smoothed dynamics of the sub-problem (rs_ocp.smoothing.SmoothedDynamics, which draws new
samples Z (N, M, nu) for the iteration when it resamples) roll the current controls out with their Jacobians
(first- or zero-order estimator), then the backward pass

    Q_x = l_x + Fx^T V'_x           Q_u = l_u + Fu^T V'_x
    Q_xx = l_xx + Fx^T V'_xx Fx     Q_ux = l_ux + Fu^T V'_xx Fx     Q_uu = l_uu + Fu^T V'_xx Fu

(second-order dynamics terms dropped) with Levenberg-Marquardt regularisation Q_uu + reg I, stop the
sub-problem when ||Q_u||_inf < alpha (tested from the second iteration of a sub-problem on: Algorithm 1's
repeat-until takes one step at least), otherwise line-search u = u_bar + a k + K (x - x_bar) on the smoothed
dynamics with the same samples (common random numbers), accepting the first step length a in 1, 1/2, ... with
an Armijo decrease whose noise-free rollout (the true dynamics under the new controls, the motion the user
runs) is finite: the samples' mean can stay finite where that rollout overflows. With eps = 0 it is classical
DDP on the true dynamics.

The Monte-Carlo noise floor of ||Q_u||_inf (noise_floor: two independent half-sample replicas of the
iteration's backward pass, every DDPOptions.noise_every iterations once a sub-problem's warm-up is done) feeds
two options: the noise-aware stop (DDPOptions.noise_stop = z: a sub-problem also ends when ||Q_u||_inf < z
times the floor) and the variance-driven sample count (Smoothing.max_samples: M doubles while the floor is above
alpha / 2, halves below alpha / 8). See docs/concepts.md for the equations and the measurements.

Control bounds (problem.u_lower / u_upper) are kept as Crocoddyl's SolverBoxDDP keeps them (Tassa et al.
2014): the feed-forward k solves the box QP of Q_uu, Q_u at each node (box_qp), the feedback rows of the
clamped controls are zero, the rollouts clip u to the box, and ||Q_u||_inf is measured on the controls that
are not held at a bound by it. The noise of the smoothing is not clipped: f_eps is the expectation over the
Gaussian around u, as in the Ipopt backend, and only the controls themselves are bounded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..validation import positive_int, real_number
from ..backends import Bounds, Policy
from ..problem import Problem, TrajectoryCostDerivatives
from ..smoothing import RESAMPLING, SmoothedDynamics
from ._continuation import LevelOutcome


@dataclass(frozen=True)
class DDPOptions:
    """reg_* bound and scale the regularisation of Q_uu; armijo is the fraction of the predicted decrease a
    step must achieve; steps are the line-search step lengths tried in order; resample: "iteration" (new
    samples every iteration, the paper's RDDP) or "sub-problem" (one frozen sample set per sub-problem, drawn
    from default_rng((seed, k)) exactly as the Ipopt backend does, so both solve the same smoothed problem);
    bounds: keep the problem's control bounds (box-QP backward pass), or ignore them (False); noise_stop: z of
    the noise-aware stop, a sub-problem also ends when ||Q_u||_inf < z * its noise floor (0: never);
    noise_every: iterations between two estimates of the noise floor in a sub-problem (see noise_floor);
    true_growth: a step is refused when the true cost of its noise-free rollout is above this multiple of that
    of the controls the sub-problem started from (inf: only non-finite rollouts are refused): a smoothed step
    can descend on the samples' mean while the motion the user runs flies off."""

    reg_init: float = 1e-9
    reg_min: float = 1e-9
    reg_max: float = 1e9
    reg_factor: float = 10.0
    armijo: float = 1e-4
    steps: tuple[float, ...] = tuple(2.0 ** -i for i in range(11))
    resample: str = "iteration"
    bounds: bool = True
    noise_stop: float = 0.0
    noise_every: int = 5
    true_growth: float = 1e3

    def __post_init__(self):
        if self.resample not in RESAMPLING:
            raise ValueError(f"resample must be one of {RESAMPLING}, got {self.resample!r}")
        real_number("noise_stop", self.noise_stop, minimum=0.0)
        positive_int("noise_every", self.noise_every)
        if isinstance(self.true_growth, bool) or not isinstance(self.true_growth, (int, float)) or \
                not self.true_growth >= 1.0:
            raise ValueError(f"true_growth must be a number >= 1 (inf: no limit), got {self.true_growth!r}")


@dataclass
class _Linearization:
    xs: np.ndarray                    # (N+1, nx)
    fx: np.ndarray                    # (N, ndx, ndx)
    fu: np.ndarray                    # (N, ndx, nu)
    costs: TrajectoryCostDerivatives

    @property
    def cost(self) -> float:
        return self.costs.cost


class DDPSolver:
    """Solves the sub-problems of a schedule by (randomized) DDP; see the module docstring. ``resample`` is the
    sampling the continuation gives its smoothed dynamics (DDPOptions.resample)."""

    finish_last = False   # the schedule's last sub-problem keeps its per-level budget

    def __init__(self, problem: Problem, options: DDPOptions | None = None):
        self.problem = problem
        self.options = options or DDPOptions()
        self.resample = self.options.resample
        nu = problem.nu
        self.bounded = self.options.bounds and (problem.u_lower is not None or problem.u_upper is not None)
        self.lower = problem.u_lower if problem.u_lower is not None else np.full(nu, -np.inf)
        self.upper = problem.u_upper if problem.u_upper is not None else np.full(nu, np.inf)
        self.passes = problem.dynamics.backend.ddp_passes(problem, Bounds(self.bounded, self.lower, self.upper))
        self._samples_carried: int | None = None   # a variance-driven M, from one sub-problem to the next

    @property
    def kernels(self) -> dict:
        """What runs each DDP pass (costs, backward, line_search): "reference", "compiled" or "casadi"."""
        return self.passes.kernels

    # -- passes ---------------------------------------------------------------------------------------------
    def linearize(self, model: SmoothedDynamics, us) -> _Linearization | str:
        """Roll us out on the smoothed dynamics with Jacobians and cost derivatives; what is not finite ("the
        rollout", "the cost") when something is not."""
        xs, est = model.rollout(self.problem.x0, us, derivatives=True)
        if not np.all(np.isfinite(xs)):
            return "the rollout"
        costs = self.passes.cost_derivatives(xs, us)
        return _Linearization(xs, est.fx, est.fu, costs) if np.isfinite(costs.cost) else "the cost"

    def backward(self, lin: _Linearization, reg: float, us: np.ndarray, keep_qu: bool = False) -> Policy | None:
        """The Gauss-Newton backward pass (the module docstring's equations, DDPPasses.backward) around the
        controls us (N, nu); None when Q_uu + reg I is not positive definite at some node. ``keep_qu``: also
        return Q_u (N, nu)."""
        return self.passes.backward(lin.fx, lin.fu, lin.costs, reg, us, keep_qu)

    def noise_floor(self, model: SmoothedDynamics, us: np.ndarray, reg: float) -> float:
        """The Monte-Carlo noise of ||Q_u||_inf at the controls us, by independent replicas: Q_u^A, Q_u^B (N, nu)
        of the backward pass (regularisation reg) on the objective smoothed with each half of the current
        samples (SmoothedDynamics.halves), and ||Q_u^A - Q_u^B||_inf / 2 over the controls not held at a bound.
        With M samples Q_u ~ (Q_u^A + Q_u^B) / 2, and Q_u^A - Q_u^B has the noise of Q_u^A + Q_u^B (exactly,
        when Q_u is linear in the samples' noise): the floor is what the largest |noise(Q_u)| looks like, the
        level below which ||Q_u||_inf cannot be told from zero. NaN for the true dynamics or M < 2, inf when a
        half's rollout or pass fails. Costs one more linearization (M samples in all), counted in ``model``."""
        halves = model.halves()
        if halves is None:
            return float("nan")
        qus = []
        for half in halves:
            lin = self.linearize(half, us)
            policy = None if isinstance(lin, str) else self.backward(lin, reg, us, keep_qu=True)
            if policy is None:
                break
            qus.append(policy.qu)
        model.absorb_counts(*halves)
        return float(np.max(np.abs(0.5 * (qus[0] - qus[1])))) if len(qus) == 2 else float("inf")

    def forward(self, model: SmoothedDynamics, lin: _Linearization, us, policy: Policy, step: float):
        """Roll out u = u_bar + step k + K (x - x_bar) on the smoothed dynamics with its current samples:
        (xs, us, cost)."""
        z, eps = model.node_samples(slice(0, self.problem.horizon))
        xs, us_new, cost, stepped = self.passes.forward(lin.xs, us, policy, step, z, eps)
        model.count(stepped, False)
        return xs, us_new, cost

    def _true_cost(self, us: np.ndarray) -> float:
        """The true cost of us (N, nu), the noise-free rollout's; NaN where that rollout overflows."""
        with np.errstate(over="ignore", invalid="ignore"):
            return self.problem.true_cost(us)

    def _increase(self, reg: float) -> float:
        return min(max(reg * self.options.reg_factor, 1e-9), self.options.reg_max)

    def _regularised_backward(self, lin: _Linearization, reg: float, us) -> tuple[Policy | None, float]:
        """The backward pass at reg, raised until Q_uu + reg I is positive definite or reg reaches reg_max:
        (policy, or None, the reg it ended at)."""
        policy = self.backward(lin, reg, us)
        while policy is None and reg < self.options.reg_max:
            reg = self._increase(reg)
            policy = self.backward(lin, reg, us)
        return policy, reg

    @staticmethod
    def _resized_samples(floor: float, alpha: float, m: int, m_least: int, m_most: int | None) -> int | None:
        """The variance-driven M for the next iteration given the noise floor (None: keep M): doubled while
        the floor is above alpha / 2, halved while it is below alpha / 8, within [m_least, m_most]."""
        if m_most is None:
            return None
        if floor > 0.5 * alpha and m < m_most:
            return min(2 * m, m_most)      # too noisy for alpha: more samples from the next iteration
        if floor < alpha / 8 and m > m_least:
            return max(m // 2, m_least)    # far below alpha: fewer
        return None

    def _line_search(self, model: SmoothedDynamics, lin: _Linearization, us, policy: Policy, true_cost: float):
        """The first step length of DDPOptions.steps whose smoothed cost decreases by the Armijo fraction of the
        predicted decrease and whose noise-free rollout is finite and costs at most true_growth times
        ``true_cost``, the true cost of the controls the sub-problem started from: (step, us, smoothed cost,
        true cost), or None. The samples' mean can stay finite, or fall, where the noise-free rollout of the
        same controls (the motion the user runs) overflows or flies off: such a step is refused like one that
        does not descend."""
        opt = self.options
        limit = opt.true_growth * true_cost if np.isfinite(true_cost) and true_cost > 0 else np.inf
        for a in opt.steps:
            with np.errstate(over="ignore", invalid="ignore"):
                _, us_new, cost_new = self.forward(model, lin, us, policy, a)
            predicted = -(a * policy.dv1 + a * a * policy.dv2)
            if np.isfinite(cost_new) and lin.cost - cost_new >= opt.armijo * predicted:
                true_new = cost_new if model.is_true else self._true_cost(us_new)
                if np.isfinite(true_new) and true_new <= limit:
                    return a, us_new, cost_new, true_new
        return None

    # -- one sub-problem ------------------------------------------------------------------------------------
    def solve_level(self, level, model: SmoothedDynamics, alpha, us, budget, min_iter, log) -> LevelOutcome:
        opt = self.options
        reg = opt.reg_init
        lin = None
        eps = model.eps
        if self.bounded:
            us = np.clip(us, self.lower, self.upper)
        m_least, m_most = model.smoothing.samples, model.smoothing.max_samples
        watch = not model.is_true and (m_most is not None or opt.noise_stop > 0)
        if m_most is not None and self._samples_carried is not None:   # the M the last sub-problem ended with
            model.resize(self._samples_carried)
        true_cost = None    # of the current controls us, once computed: it does not change until a step is taken
        best = None         # (true cost, us) of the best accepted iterate
        level_true_cost = None   # of the controls the sub-problem started from: what steps may not outgrow

        def end(status: str, message: str = "", detail: dict | None = None) -> LevelOutcome:
            return LevelOutcome(us, status, message, detail, best)
        for done in range(budget):
            if lin is None or model.resamples:
                model.next_iteration()
                lin = self.linearize(model, us)
                if isinstance(lin, str):
                    return end("diverged", f"sub-problem {level}: {lin} of the current controls "
                                                        f"is not finite (eps={eps:.3g})")
            policy, reg = self._regularised_backward(lin, reg, us)
            if policy is None:
                return end("stalled", f"sub-problem {level}: Q_uu not positive definite at "
                                                   f"reg={reg:.1e}")
            if done >= min_iter and policy.qu_inf < alpha:  # Algorithm 1's repeat-until: one step at least
                return end("converged", detail=dict(qu_inf=policy.qu_inf, end="alpha",
                                                                 samples=model.smoothing.samples))
            floor, resize_to, m = float("nan"), None, model.smoothing.samples
            if watch and done >= min_iter and (done - min_iter) % opt.noise_every == 0:
                floor = self.noise_floor(model, us, reg)
                resize_to = self._resized_samples(floor, alpha, m, m_least, m_most)
                if resize_to is None and opt.noise_stop > 0 and np.isfinite(floor) and \
                        policy.qu_inf < opt.noise_stop * floor:
                    return end("converged", detail=dict(qu_inf=policy.qu_inf, end="noise",
                                                                     noise_floor=floor, samples=m))
            if true_cost is None:
                true_cost = lin.cost if model.is_true else self._true_cost(us)
            if level_true_cost is None:
                level_true_cost = true_cost
            accepted = self._line_search(model, lin, us, policy, level_true_cost)
            if accepted is None:
                record_cost, step = lin.cost, 0.0
                reg = self._increase(reg)
            else:
                step, us, record_cost, true_cost = accepted
                if best is None or true_cost < best[0]:
                    best = (true_cost, us)
                lin = None
                reg = max(reg / opt.reg_factor, opt.reg_min)
            stop = log(dict(level=level, eps=eps, alpha=alpha, smoothed_cost=record_cost, true_cost=true_cost,
                            qu_inf=policy.qu_inf, step=step, reg=reg, noise_floor=floor,
                            samples=0 if model.is_true else m), us)
            if stop:
                return end("stopped")
            if resize_to is not None:
                model.resize(resize_to)
                self._samples_carried = resize_to
                lin = None
            if accepted is None and reg >= opt.reg_max:
                return end("stalled", f"sub-problem {level}: no descent step at reg={opt.reg_max:.0e}")
        return end("max_iter", f"sub-problem {level} (eps={eps:.3g}) not solved to alpha={alpha:.3g} "
                                            f"within {budget} iterations",
                            detail=dict(end="budget", samples=0 if model.is_true else model.smoothing.samples))
