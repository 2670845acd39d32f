"""One conformance test for every backend on every problem, against the reference backend (the readable oracle),
the way Crocoddyl checks each C++ action model against its Python twin with one abstract test case.

For each (problem, backend) pair, at the states of a reference rollout of noisy controls over the first 40
nodes, the same quantities are computed by both backends on the same arrays and compared relative to their
scale (each row's largest entry, at least 1e-3 of the largest overall; see Worst.compare):

- step and jacobians: x+, and (Fx, Fu), at the nodes where the reference polished an exact mode and both
  found the same modes (a state between several solutions of the Coulomb problem is counted, at most 2);
- smoothed, first- and zero-order: the estimates x_next, fx, fu and their standard errors on the same samples;
- rollout: each node of the backend's smoothed rollout against the reference's estimate from its state (end
  to end, a contact switch can amplify a rounding difference of 1e-15 to 1e-4);
- cost_derivatives along the reference rollout; backward: the policy (k, K, dv1, dv2, ||Q_u||) on the
  reference's linearization, with controls beyond the bounds where the problem has bounds;
- line_search: the backend's policy rollout node by node (the clipped controls, the reference's smoothed step,
  the reference cost of what it returned).

``python tests/test_backend_conformance.py`` prints the table of the worst disagreements.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import problems
from rs_ocp import Smoothing, SmoothedDynamics
from rs_ocp.backends import Bounds

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import friction_systems  # noqa: E402

NODES = 40
# relative to each row's scale; the backends differ by rounding only (the compiled core sums in another order and
# factorises with Eigen instead of LAPACK): at worst 2e-15 (step), 5e-12 (jacobians), 7e-13 (smoothed), 4e-15
# (rollout), 2e-16 (costs), 2e-13 (backward) and 2e-14 (line search), so these leave a margin of 14-70; a
# relative error of 1e-9 in the compiled Fu's position rows fails the smoothed check on every compiled pair
TOLERANCES = {"step": 1e-13, "jacobians": 1e-10, "smoothed": 1e-11, "rollout": 1e-12, "cost_derivatives": 1e-14,
              "backward": 1e-11, "line_search": 1e-12}

SHIPPED = ["pendulum", "pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift",
           "cube-slide", "quadrotor-takeoff", "solo-leg-jump"]
SYMBOLIC = {"symbolic-pendulum": friction_systems.pendulum, "symbolic-block": friction_systems.block,
            "symbolic-cartpole": friction_systems.cartpole}
CASES = [(name, "compiled") for name in SHIPPED] + [(name, "casadi") for name in SYMBOLIC]


def make_pair(name: str, backend: str):
    """The problem, shortened to NODES nodes, on the reference and on ``backend``."""
    if name in SYMBOLIC:
        problem = SYMBOLIC[name](horizon=NODES)
        if name == "symbolic-block":   # bounds, so that the box QP and the clipped rollout are compared too
            problem.u_lower, problem.u_upper = np.array([-0.8]), np.array([1.2])
    else:
        problem = problems.make(name, horizon=NODES)
    return problem.on_backend("reference"), problem.on_backend(backend)


class Worst:
    """The worst relative disagreement seen per quantity."""

    def __init__(self):
        self.values: dict[str, float] = {}
        self.mode_disagreements = 0

    def compare(self, quantity: str, a, b) -> None:
        """Record max |a - b| / scale, the scale of each entry its row's (the last axis'): max |b| over the row,
        at least 1e-3 of the largest |b| (and 1), so that an error in a small block of a matrix (the position
        rows of Fu, dt times the velocity rows) is not hidden by the large ones, nor rounding noise in a row
        that is zero magnified."""
        a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
        assert a.shape == b.shape, f"{quantity}: shapes {a.shape} and {b.shape}"
        both = np.isfinite(a) & np.isfinite(b)
        assert np.array_equal(np.isfinite(a), np.isfinite(b)), f"{quantity}: not finite at different entries"
        if not both.any():
            return
        magnitude = np.where(both, np.abs(b), 0.0)
        floor = max(1.0, float(magnitude.max())) * (1e-3 if b.ndim > 1 else 1.0)
        scale = np.maximum(magnitude.max(axis=-1, keepdims=True), floor)
        error = float(np.max(np.where(both, np.abs(a - b), 0.0) / scale))
        self.values[quantity] = max(self.values.get(quantity, 0.0), error)


def measure(name: str, backend: str) -> Worst:
    """Every quantity of the module docstring for (problem, backend) against the reference."""
    ref, fast = make_pair(name, backend)
    worst = Worst()
    rng = np.random.default_rng(7)
    eps = ref.defaults.schedule.eps0
    us = ref.initial_controls() + 0.3 * eps * rng.standard_normal((ref.horizon, ref.nu))
    xs = ref.rollout(us)
    _points(ref, fast, xs, us, worst)
    for estimator in ("first-order", "zero-order"):
        _smoothed(ref, fast, xs, us, Smoothing(4, estimator), eps, worst)
    _ddp_passes(ref, fast, us, eps, rng, worst)
    return worst


def _points(ref, fast, xs, us, worst: Worst) -> None:
    contact = hasattr(ref.dynamics, "solution")
    for x, u in zip(xs[:-1], us):
        if contact:
            sa, sb = fast.dynamics.solution(x, u), ref.dynamics.solution(x, u)
            if sa.modes != sb.modes or sa.polished != sb.polished or not sb.polished:
                worst.mode_disagreements += sa.modes != sb.modes or sa.polished != sb.polished
                continue
        a, b = fast.dynamics.backend.linearize(x, u), ref.dynamics.backend.linearize(x, u)
        worst.compare("step", fast.dynamics.backend.step(x, u), ref.dynamics.backend.step(x, u))
        worst.compare("step", a[0], b[0])
        worst.compare("jacobians", a[1], b[1])
        worst.compare("jacobians", a[2], b[2])


def _layers(ref, fast, smoothing: Smoothing, eps: float):
    return [SmoothedDynamics.for_sub_problem(p.dynamics, smoothing, eps, p.horizon, 3, 0) for p in (ref, fast)]


def _smoothed(ref, fast, xs, us, smoothing: Smoothing, eps: float, worst: Worst) -> None:
    slow, quick = _layers(ref, fast, smoothing, eps)
    ea, eb = quick.evaluate(xs[:-1], us, stderr=True), slow.evaluate(xs[:-1], us, stderr=True)
    for field in ("x_next", "fx", "fu", "x_stderr", "fu_stderr"):
        worst.compare("smoothed", getattr(ea, field), getattr(eb, field))
    xs_fast, _ = quick.rollout(fast.x0, us, derivatives=False)
    finite = np.all(np.isfinite(xs_fast), axis=1)[:-1] & np.all(np.isfinite(xs_fast[1:]), axis=1)
    at = slow.evaluate(xs_fast[:-1][finite], us[finite], derivatives=False)
    worst.compare("rollout", xs_fast[1:][finite], at.x_next)
    assert quick.dynamics_evals == slow.dynamics_evals and quick.jacobian_evals == slow.jacobian_evals


def _ddp_passes(ref, fast, us, eps: float, rng, worst: Worst) -> None:
    from rs_ocp.solvers.ddp import DDPSolver

    if ref.u_upper is not None:
        width = ref.u_upper - ref.u_lower
        us = rng.uniform(ref.u_lower - 0.2 * width, ref.u_upper + 0.2 * width, us.shape)
    slow_solver, quick_solver = DDPSolver(ref), DDPSolver(fast)
    slow, quick = _layers(ref, fast, Smoothing(4), eps)
    lin = slow_solver.linearize(slow, us)
    lin_fast = quick_solver.linearize(quick, us)
    for field in ("cost", "lx", "lu", "lxx", "luu", "lux"):
        worst.compare("cost_derivatives", getattr(quick_solver.passes.cost_derivatives(lin.xs, us), field),
                      getattr(lin.costs, field))
    assert not isinstance(lin_fast, str)
    pa, pb = quick_solver.backward(lin, 1e-6, us), slow_solver.backward(lin, 1e-6, us)
    for a, b in [(pa.k, pb.k), (pa.K, pb.K), (pa.dv1, pb.dv1), (pa.dv2, pb.dv2), (pa.qu_inf, pb.qu_inf)]:
        worst.compare("backward", a, b)
    if slow_solver.bounded:   # the box QP is active somewhere, or the bounds would not be compared
        assert np.any(pb.K == 0.0)
    step = 0.5
    bounds: Bounds = slow_solver.passes.bounds
    state = ref.dynamics.state
    for solver, model in ((quick_solver, quick), (slow_solver, slow)):   # the reference's own rollout too
        (xs_new, us_new, cost, _, _, _), = solver.rollouts(model, lin, us, pb, (step,))
        expected = np.array([us[t] + step * pb.k[t] + pb.K[t] @ state.difference(lin.xs[t], xs_new[t])
                             for t in range(ref.horizon)])
        if bounds.bounded:
            expected = np.clip(expected, bounds.lower, bounds.upper)
        worst.compare("line_search", us_new, expected)
        worst.compare("line_search", xs_new[1:], np.array([slow.step(t, xs_new[t], us_new[t])
                                                           for t in range(ref.horizon)]))
        worst.compare("line_search", cost, ref.cost(xs_new, us_new))


@pytest.mark.parametrize("name,backend", CASES)
def test_backend_agrees_with_the_reference(name, backend):
    worst = measure(name, backend)
    assert worst.mode_disagreements <= 2
    assert set(worst.values) == set(TOLERANCES), f"quantities not compared: {set(TOLERANCES) - set(worst.values)}"
    over = [f"{q}: {worst.values[q]:.2e} > {tol:.0e}" for q, tol in TOLERANCES.items() if worst.values[q] > tol]
    assert not over, "; ".join(over)


if __name__ == "__main__":
    table = {case: measure(*case) for case in CASES}
    print(f"{'problem':28s} {'backend':9s} " + " ".join(f"{q:>16s}" for q in TOLERANCES) + "  modes")
    for (name, backend), worst in table.items():
        print(f"{name:28s} {backend:9s} " + " ".join(f"{worst.values.get(q, float('nan')):16.1e}"
                                                    for q in TOLERANCES) + f"  {worst.mode_disagreements}")
    print(f"{len(CASES)} (problem, backend) pairs x {len(TOLERANCES)} quantities = {len(CASES) * len(TOLERANCES)}"
          f" cases; worst per quantity: " + ", ".join(f"{q} {max(w.values[q] for w in table.values()):.1e}"
                                                     for q in TOLERANCES))
