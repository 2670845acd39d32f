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

State, path and terminal constraints (problem.constraints) are taken by an augmented-Lagrangian outer loop
folded into each sub-problem (rs_ocp.solvers.augmented_lagrangian): its terms bind the nominal rollout of the
smoothed dynamics, the multipliers are updated whenever ||Q_u||_inf < alpha with a violation above the
problem's constraint_tol, every DDPOptions.multiplier_every iterations while it is not, and once more when
a sub-problem ends on its budget (for the next noise level); the sub-problem ends when both are met; a
constrained problem's last sub-problem gets the rest of the iteration budget. The Result keeps the last
backward pass's gains K_t, k_t (Result.sensitivities) and the constraints' multipliers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..validation import positive_int, real_number
from ..backends import Bounds, Policy
from ..problem import Problem, TrajectoryCostDerivatives
from ..smoothing import RESAMPLING, SmoothedDynamics
from ._continuation import LevelOutcome
from .augmented_lagrangian import AugmentedLagrangian


SEARCHES = ("grid", "golden")


@dataclass(frozen=True)
class TimeShift:
    """How ``time_shift_polish`` searches the shifts [nodes]: search "grid" (every ``step`` nodes over
    ``shifts``, then around the best; for costs with several valleys over the shifts) or "golden" (a
    golden-section search down to a bracket ``step`` wide; for a cost with one valley, in a fraction of the
    polishes); shifts (low, high), None: [-N // 10, N // 2]; step None: max(1, N // 25) for "grid",
    max(2, N // 20) for "golden"; each shift polished by classical DDP for ``scan_iter`` iterations (None:
    ``max_iter``), the best one's polish continued to ``max_iter`` in all."""

    search: str = "grid"
    shifts: tuple[int, int] | None = None
    step: int | None = None
    scan_iter: int | None = None
    max_iter: int = 50

    def __post_init__(self):
        if self.search not in SEARCHES:
            raise ValueError(f"search must be one of {SEARCHES}, got {self.search!r}")
        for name in ("step", "scan_iter"):
            if getattr(self, name) is not None:
                positive_int(name, getattr(self, name))
        positive_int("max_iter", self.max_iter)


@dataclass(frozen=True)
class ControlScaling:
    """How ``control_scaling_polish`` searches the controls' amplitudes: in each of at most ``rounds`` rounds,
    every control channel of the best controls so far multiplied by each factor of ``scales`` (clipped to the
    bounds), each candidate polished by classical DDP for at most ``max_iter`` iterations; a round that improves
    nothing ends the search."""

    scales: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.25)
    max_iter: int = 100
    rounds: int = 3

    def __post_init__(self):
        scales = tuple(self.scales) if isinstance(self.scales, (tuple, list)) else None
        if not scales or any(isinstance(s, bool) or not isinstance(s, (int, float)) or not np.isfinite(s) or s < 0
                             or s == 1 for s in scales):
            raise ValueError(f"scales must be a non-empty tuple of finite factors >= 0 other than 1, got "
                             f"{self.scales!r}")
        object.__setattr__(self, "scales", tuple(float(s) for s in scales))
        positive_int("max_iter", self.max_iter)
        positive_int("rounds", self.rounds)


@dataclass(frozen=True)
class StopRelease:
    """How ``stop_release_polish`` takes a solution off the joint stops it rests on: the stops the true rollout
    reaches within ``touch_tol`` (the joint's unit: rad, m) at some node, other than those the start rests on,
    are replaced by path constraints, the controls polished there by classical DDP (augmented Lagrangian) for
    at most ``max_iter`` iterations, then on the true problem for at most ``max_iter`` more."""

    max_iter: int = 300
    touch_tol: float = 1e-3

    def __post_init__(self):
        positive_int("max_iter", self.max_iter)
        real_number("touch_tol", self.touch_tol, minimum=0.0, strict=True)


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
    can descend on the samples' mean while the motion the user runs flies off; penalty_init, penalty_factor,
    penalty_max: the augmented Lagrangian's penalty for a constrained problem (its start, its growth when the
    violation does not fall fourfold between two multiplier updates, its cap); multiplier_every: iterations
    after which the multipliers are updated even though ||Q_u||_inf is still above alpha (under smoothing a
    sub-problem often ends on its budget before that); time_shift: end a smoothed solve with the time-shift
    search (rs_ocp.solvers.time_shift.with_time_shift: the controls shifted in time, each shift polished on
    the true problem, the best kept where it ranks first), for problems whose contact events local methods
    cannot move earlier; True runs it at time_shift_polish's defaults, a rs_ocp.TimeShift with its settings;
    control_scaling: then the control-scaling search (rs_ocp.solvers.control_scaling.with_control_scaling: one
    control's amplitude scaled, each candidate polished on the true problem), for problems whose solutions rest
    a joint on a stop or a contact where its torque has no gradient; True at ControlScaling's defaults, a
    rs_ocp.ControlScaling with its settings; stop_release: then the stop-release polish
    (rs_ocp.solvers.stop_release.with_stop_release: the joint stops the solution rests on replaced by path
    constraints for one polish, then the true problem's), for the same problems; True at StopRelease's
    defaults, a rs_ocp.StopRelease with its settings."""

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
    penalty_init: float = 1.0
    penalty_factor: float = 10.0
    penalty_max: float = 1e8
    multiplier_every: int = 10
    time_shift: bool | TimeShift = False
    control_scaling: bool | ControlScaling = False
    stop_release: bool | StopRelease = False

    def __post_init__(self):
        if self.resample not in RESAMPLING:
            raise ValueError(f"resample must be one of {RESAMPLING}, got {self.resample!r}")
        real_number("noise_stop", self.noise_stop, minimum=0.0)
        positive_int("noise_every", self.noise_every)
        if isinstance(self.true_growth, bool) or not isinstance(self.true_growth, (int, float)) or \
                not self.true_growth >= 1.0:
            raise ValueError(f"true_growth must be a number >= 1 (inf: no limit), got {self.true_growth!r}")
        real_number("penalty_init", self.penalty_init, minimum=0.0, strict=True)
        real_number("penalty_factor", self.penalty_factor, minimum=1.0)
        real_number("penalty_max", self.penalty_max, minimum=self.penalty_init)
        positive_int("multiplier_every", self.multiplier_every)
        if not isinstance(self.time_shift, (bool, TimeShift)):
            raise TypeError(f"time_shift must be a bool or a rs_ocp.TimeShift, got {type(self.time_shift).__name__}")
        if not isinstance(self.control_scaling, (bool, ControlScaling)):
            raise TypeError(f"control_scaling must be a bool or a rs_ocp.ControlScaling, got "
                            f"{type(self.control_scaling).__name__}")
        if not isinstance(self.stop_release, (bool, StopRelease)):
            raise TypeError(f"stop_release must be a bool or a rs_ocp.StopRelease, got "
                            f"{type(self.stop_release).__name__}")

    @property
    def time_shift_settings(self) -> TimeShift | None:
        """The time-shift search's settings (None: no search)."""
        return TimeShift() if self.time_shift is True else self.time_shift or None

    @property
    def control_scaling_settings(self) -> ControlScaling | None:
        """The control-scaling search's settings (None: no search)."""
        return ControlScaling() if self.control_scaling is True else self.control_scaling or None

    @property
    def stop_release_settings(self) -> StopRelease | None:
        """The stop-release polish's settings (None: none)."""
        return StopRelease() if self.stop_release is True else self.stop_release or None


@dataclass
class _Linearization:
    xs: np.ndarray                    # (N+1, nx)
    fx: np.ndarray                    # (N, ndx, ndx)
    fu: np.ndarray                    # (N, ndx, nu)
    costs: TrajectoryCostDerivatives   # with the augmented Lagrangian's terms of a constrained problem
    plain_cost: float                  # the problem's own cost of the rollout, without them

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
        o = self.options
        self.al = AugmentedLagrangian(problem, o.penalty_init, o.penalty_factor, o.penalty_max) \
            if problem.constraints else None
        self.finish_last = self.al is not None   # a constrained problem's last sub-problem: the rest of the budget
        self.final_sub_problem = True   # whether the sub-problem solve_level is given is the schedule's last
        self.true_evaluation = problem.true_evaluation   # the continuation's remembering one, during a solve
        self.sensitivities: dict = {}   # the last backward pass's gains, the multipliers (Result.sensitivities)

    @property
    def kernels(self) -> dict:
        """What runs each DDP pass (costs, backward, line_search): "reference", "compiled" or "casadi"."""
        return self.passes.kernels

    # -- passes ---------------------------------------------------------------------------------------------
    def linearize(self, model: SmoothedDynamics, us, xs: np.ndarray | None = None) -> _Linearization | str:
        """Roll us out on the smoothed dynamics with Jacobians and cost derivatives; what is not finite ("the
        rollout", "the cost") when something is not. ``xs`` (N+1, nx): the rollout of us on these dynamics with
        their current samples, where the line search has just made it; then the Jacobians are evaluated at
        those states (the nodes independent of one another, so the compiled backend shares whole nodes out
        over its threads, and on the true dynamics reuses the line search's solves of those nodes) instead of
        rolling out again."""
        if xs is None:
            xs, est = model.rollout(self.problem.x0, us, derivatives=True)
        else:
            est = model.evaluate(xs[:-1], us, derivatives=True)
        if not np.all(np.isfinite(xs)):
            return "the rollout"
        costs = self.passes.cost_derivatives(xs, us)
        plain = costs.cost
        if self.al is not None:
            self.al.add_derivatives(costs, xs, us)
        return _Linearization(xs, est.fx, est.fu, costs, plain) if np.isfinite(costs.cost) else "the cost"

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

    def rollouts(self, model: SmoothedDynamics, lin: _Linearization, us, policy: Policy, steps) -> list:
        """For each step length a of ``steps`` (at once where the backend can), u = u_bar + a k + K (x - x_bar)
        rolled out on the smoothed dynamics with its current samples, not counted in ``model``: [(xs (N+1, nx),
        us (N, nu), cost with the augmented Lagrangian's terms, the problem's own cost, the true rollout of us
        where the backend made it beside or None, the nodes stepped)]."""
        z, eps = model.node_samples(slice(0, self.problem.horizon))
        rolled = self.passes.forward_steps(lin.xs, us, policy, tuple(steps), z, eps)
        out = []
        for xs, us_new, cost, stepped, true_xs in rolled:
            plain = cost
            if self.al is not None and np.isfinite(cost):
                cost = cost + self.al.value(xs, us_new)
            out.append((xs, us_new, cost, plain, true_xs, stepped))
        return out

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

    def _true(self, model: SmoothedDynamics, us: np.ndarray, xs: np.ndarray | None = None, plain=None,
              true_xs: np.ndarray | None = None):
        """(true cost, max violation, true rollout xs) of us (N, nu); on the true model the rollout xs and its
        plain cost already computed are those; ``true_xs``: the true rollout, where already made."""
        if model.is_true and xs is not None:
            return plain, self.problem.max_violation(xs, us), xs
        xs, cost, violation = self.true_evaluation(us, true_xs)
        return cost, violation, xs

    def _line_search(self, model: SmoothedDynamics, lin: _Linearization, us, policy: Policy, true_cost: float):
        """The first step length of DDPOptions.steps whose smoothed cost decreases by the Armijo fraction of the
        predicted decrease and whose noise-free rollout is finite and costs at most true_growth times
        ``true_cost``, the true cost of the controls the sub-problem started from: (step, us, smoothed cost,
        (true cost, max violation, true rollout), the smoothed rollout xs), or None. The samples' mean can stay
        finite, or fall, where the noise-free rollout of the same controls (the motion the user runs) overflows
        or flies off: such a step is refused like one that does not descend. Where the backend can (the true
        dynamics on the compiled core's threads) the step lengths are rolled out a thread's worth at a time; the
        evaluations counted are those of the rollouts the search takes in order, so a Result does not depend on
        the threads."""
        opt = self.options
        limit = opt.true_growth * true_cost if np.isfinite(true_cost) and true_cost > 0 else np.inf
        width = self.passes.line_search_width(model.eps)   # step lengths rolled out at once (on the threads)
        for first in range(0, len(opt.steps), width):
            steps = opt.steps[first:first + width]
            with np.errstate(over="ignore", invalid="ignore"):
                rolled = self.rollouts(model, lin, us, policy, steps)
            for a, (xs_new, us_new, cost_new, plain, true_xs, stepped) in zip(steps, rolled):
                model.count(stepped, False)   # the rollouts the search takes in order, whatever ran beside
                predicted = -(a * policy.dv1 + a * a * policy.dv2)
                if np.isfinite(cost_new) and lin.cost - cost_new >= opt.armijo * predicted:
                    true_new = self._true(model, us_new, xs_new, plain, true_xs)
                    if np.isfinite(true_new[0]) and true_new[0] <= limit:
                        return a, us_new, cost_new, true_new, xs_new
        return None

    def _multipliers(self) -> dict:
        """The augmented Lagrangian's multipliers, per constraint (nodes, dim), as Result.sensitivities keys."""
        return {f"lam_constraint_{k}": m.copy() for k, m in enumerate(self.al.multipliers)}

    def warm_start(self, sensitivities: dict) -> None:
        """Start the augmented Lagrangian from an earlier Result's constraint multipliers (init=result)."""
        if self.al is not None:
            keys = [f"lam_constraint_{k}" for k in range(len(self.problem.constraints))]
            if all(k in sensitivities for k in keys):
                self.al.load([sensitivities[k] for k in keys])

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
        true = None   # (true cost, max violation, true rollout) of the current controls us, once computed
        rolled = None   # the smoothed rollout of us with the current samples, where the line search made it
        best = None         # (true cost, max violation, us) of the best accepted iterate
        level_true_cost = None   # of the controls the sub-problem started from: what steps may not outgrow
        p = self.problem

        def end(status: str, message: str = "", detail: dict | None = None) -> LevelOutcome:
            if self.al is not None:   # the violation of the nominal rollout; one that ends on its budget
                xs = lin.xs if isinstance(lin, _Linearization) else model.rollout(p.x0, us, derivatives=False)[0]
                violation = self.al.violation(xs, us)   # NaN where the rollout is not finite
                if status == "max_iter" and violation > p.constraint_tol:
                    self.al.update(xs, us, solved=False)   # the multipliers, for the next noise level
                self.sensitivities.update(self._multipliers())
                detail = dict(detail or {}, violation=violation, penalty=self.al.penalty)
            return LevelOutcome(us, status, message, detail, best)

        def feasible(solved: bool) -> bool:
            """Whether the nominal rollout meets the constraints; if not, the multipliers are updated (the
            sub-problem goes on with the new augmented cost; ``solved``: to alpha)."""
            nonlocal lin, since_update
            since_update = 0
            if self.al is None or self.al.violation(lin.xs, us) <= p.constraint_tol:
                return True
            self.al.update(lin.xs, us, solved)
            lin = None
            return False
        if self.al is not None:
            self.al.start_sub_problem(final=self.final_sub_problem)
        since_update = 0   # iterations since the multipliers were last updated (or found feasible)
        for done in range(budget):   # a multiplier update takes one pass of the budget
            if lin is None or model.resamples:
                model.next_iteration()
                lin = self.linearize(model, us, None if model.resamples else rolled)
                if isinstance(lin, str):
                    return end("diverged", f"sub-problem {level}: {lin} of the current controls "
                                                        f"is not finite (eps={eps:.3g})")
            if self.al is not None and since_update >= opt.multiplier_every and not feasible(False):
                continue
            policy, reg = self._regularised_backward(lin, reg, us)
            if policy is None:
                return end("stalled", f"sub-problem {level}: Q_uu not positive definite at "
                                                   f"reg={reg:.1e}")
            self.sensitivities.update(K=policy.K, k=policy.k)
            if done >= min_iter and policy.qu_inf < alpha:  # Algorithm 1's repeat-until: one step at least
                if feasible(True):
                    return end("converged", detail=dict(qu_inf=policy.qu_inf, end="alpha",
                                                        samples=model.smoothing.samples))
                continue
            floor, resize_to, m = float("nan"), None, model.smoothing.samples
            if watch and done >= min_iter and (done - min_iter) % opt.noise_every == 0:
                floor = self.noise_floor(model, us, reg)
                resize_to = self._resized_samples(floor, alpha, m, m_least, m_most)
                if resize_to is None and opt.noise_stop > 0 and np.isfinite(floor) and \
                        policy.qu_inf < opt.noise_stop * floor:
                    if feasible(True):
                        return end("converged", detail=dict(qu_inf=policy.qu_inf, end="noise",
                                                            noise_floor=floor, samples=m))
                    continue
            if true is None:
                true = self._true(model, us, lin.xs, lin.plain_cost)
            if level_true_cost is None:
                level_true_cost = true[0]
            accepted = self._line_search(model, lin, us, policy, level_true_cost)
            if accepted is None:
                record_cost, step = lin.cost, 0.0
                reg = self._increase(reg)
            else:
                step, us, record_cost, true, rolled = accepted
                if best is None or p.rank(true[0], true[1]) < p.rank(best[0], best[1]):
                    best = (true[0], true[1], us)
                lin = None
                reg = max(reg / opt.reg_factor, opt.reg_min)
            stop = log(dict(level=level, eps=eps, alpha=alpha, smoothed_cost=record_cost, true_cost=true[0],
                            qu_inf=policy.qu_inf, step=step, reg=reg, noise_floor=floor, violation=true[1],
                            samples=0 if model.is_true else m), us, true[2])
            since_update += 1
            if stop:
                return end("stopped")
            if resize_to is not None:
                model.resize(resize_to)
                self._samples_carried = resize_to
                lin = rolled = None   # other samples: the line search's rollout is not theirs
            if accepted is None and reg >= opt.reg_max:
                return end("stalled", f"sub-problem {level}: no descent step at reg={opt.reg_max:.0e}")
        return end("max_iter", f"sub-problem {level} (eps={eps:.3g}) not solved to alpha={alpha:.3g} "
                                            f"within {budget} iterations",
                            detail=dict(end="budget", samples=0 if model.is_true else model.smoothing.samples))


def feedback_gains(problem: Problem, us: np.ndarray) -> np.ndarray:
    """The time-varying LQR gains K (N, nu, ndx) of the true dynamics linearized along the rollout of us
    (N, nu), from one Gauss-Newton backward pass of the cost (constraints left out, control bounds kept):
    the feedback of a Result that has none of its own (an Ipopt solve)."""
    plain = replace(problem, constraints=())
    solver = DDPSolver(plain)
    lin = solver.linearize(SmoothedDynamics.true(plain.dynamics), us)
    if isinstance(lin, str):
        raise ValueError(f"feedback_gains: {lin} of the controls is not finite")
    policy, _ = solver._regularised_backward(lin, solver.options.reg_init, us)
    if policy is None:
        raise ValueError("feedback_gains: Q_uu is not positive definite along the trajectory")
    return policy.K
