"""The stop-release polish (rs_ocp.solvers.stop_release): one-sided joint stops, which stops it releases, and
that it leads a joint off a stop where classical DDP, whose torque gradient the stop takes, cannot."""

import numpy as np
import pytest

import problems
import rs_ocp
from problems.pendulum import build_model as build_pendulum
from rs_ocp import (AdaptiveSchedule, ControlCost, DDPOptions, MethodDefaults, NCPDynamics, Problem,
                    SolverDefaults, StateCost, StopRelease, released_problem, stop_release_polish, touched_stops)

DT, STOP, TARGET, HORIZON = 1e-2, 0.5, 0.3, 60


def pendulum(limits=(-STOP, STOP), backend="auto"):
    return NCPDynamics(build_pendulum(), DT, joint_limits={"pivot": limits}, backend=backend)


def trap() -> Problem:
    """A pendulum that must end at TARGET, at rest, from controls that hold it on its upper stop STOP: there
    the stop takes every torque, so the terminal cost has no gradient in any control (no control cost)."""
    dyn = pendulum()
    return Problem(name="pendulum-on-its-stop", dynamics=dyn, running_cost=ControlCost(2, 1, 0.0),
                   terminal_cost=StateCost(dyn.state, 1, np.array([100.0, 1.0]), np.array([TARGET, 0.0])),
                   x0=np.zeros(2), horizon=HORIZON, dt=DT,
                   success_fn=lambda xs, us: bool(abs(xs[-1, 0] - TARGET) < 0.01),
                   success_description="theta_N within 0.01 rad of TARGET", u_init=np.array([15.0]),
                   defaults=SolverDefaults(AdaptiveSchedule(eps0=1.0, alpha0=1e-3, eps_min=1e-2, alpha_min=1e-6),
                                           ddp=MethodDefaults(samples=2, max_iter=100, max_iter_per_level=10)))


class TestOneSidedStops:
    def test_an_infinite_side_has_no_stop_and_the_backends_agree(self):
        compiled, reference = pendulum((-np.inf, STOP)), pendulum((-np.inf, STOP), backend="reference")
        assert compiled.backend.name == "compiled" and compiled.nc == reference.nc == 1
        assert compiled.pieces[-1].row_labels == ["limit pivot upper"]
        x_up, x_down = np.zeros(2), np.zeros(2)
        for _ in range(200):
            x_up = compiled.step(x_up, np.array([15.0]))
            x_down = compiled.step(x_down, np.array([-15.0]))
            np.testing.assert_allclose(reference.step(x_up, np.array([15.0])), compiled.step(x_up, np.array([15.0])),
                                       atol=1e-12)
        assert x_up[0] == pytest.approx(STOP, abs=1e-9)   # held by its stop
        assert x_down[0] < -1.0                           # past where a lower stop would be: none there

    def test_both_sides_infinite_is_refused(self):
        with pytest.raises(ValueError, match="joint_limits"):
            pendulum((-np.inf, np.inf))

    def test_with_joint_limits_keeps_the_rest(self):
        dyn = pendulum()
        dyn.configure_solver(tol=1e-12, max_iter=500, verify_every=0)
        other = dyn.with_joint_limits({"pivot": (-np.inf, 0.2)})
        assert other.joint_limits == {"pivot": (-np.inf, 0.2)} and dyn.joint_limits == {"pivot": (-STOP, STOP)}
        assert (other.tol, other.max_iter, other.verify_every, other.backend.name) == (1e-12, 500, 0, "compiled")
        assert other.dt == dyn.dt and other.nc == 1 and dyn.nc == 2
        assert other.step(np.array([0.1, 0.0]), np.array([15.0]))[0] <= 0.2 + 1e-9


class TestWhichStops:
    def test_the_stops_reached_after_the_start(self):
        p = trap()
        assert touched_stops(p, p.rollout(np.full((HORIZON, 1), 15.0))) == [("pivot", "upper")]
        assert touched_stops(p, p.rollout(np.full((HORIZON, 1), -15.0))) == [("pivot", "lower")]
        assert touched_stops(p, p.rollout(np.zeros((HORIZON, 1)))) == []

    def test_a_stop_the_start_rests_on_stays_and_so_do_unactuated_joints(self):
        p = problems.make("solo-leg-jump", horizon=10)
        xs = np.repeat(p.x0[None], 11, axis=0)   # the knee on its stop at every node, the start's too
        xs[4, 0] = 0.07                          # the carriage on its guide's lower stop: unactuated
        xs[6, 1] = np.pi / 2                     # the hip on its upper stop
        xs[7, 2] = -np.pi                        # the knee folded onto its lower stop
        assert touched_stops(p, xs) == [("FL_HFE", "upper"), ("FL_KFE", "lower")]

    def test_the_released_problem(self):
        p = trap()
        free = released_problem(p, [("pivot", "upper")])
        assert free.dynamics.joint_limits == {"pivot": (-STOP, np.inf)} and free.dynamics.nc == 1
        (bound,) = free.constraints
        assert bound.value(np.array([STOP + 0.1, 0.0]), None) == pytest.approx([0.1])
        assert p.constraints == () and p.dynamics.nc == 2   # the problem itself is unchanged
        with pytest.raises(ValueError, match="stops"):
            released_problem(p, [("elbow", "upper")])


class TestPolish:
    def test_it_leaves_the_stop_where_classical_ddp_stalls(self):
        p = trap()
        start = np.full((HORIZON, 1), 15.0)
        stuck = rs_ocp.solve(p, "ddp", us_init=start, max_iter=100)
        assert stuck.cost == pytest.approx(100 * (STOP - TARGET) ** 2, rel=1e-6)   # no gradient on the stop
        polished = stop_release_polish(p, start, max_iter=100)
        assert polished.success and polished.cost < 1e-3
        record = polished.extra["stop_release"]
        assert record["candidates"][record["chosen"]]["released"] == ["pivot upper"]
        assert record["candidates"][0]["released_violation"] <= p.constraint_tol
        assert record["iterations"] > polished.iterations   # the released polish's iterations counted too
        # the first success is the true problem's: after the released polish's iterations, whose own successes
        # (on the released problem) do not count
        released = rs_ocp.solve(released_problem(p, [("pivot", "upper")]), "ddp", us_init=start, max_iter=100)
        true = rs_ocp.solve(p, "ddp", us_init=released.us, max_iter=100)
        assert released.extra["first_success"] is not None and true.extra["first_success"] is not None
        assert record["first_success"] == released.iterations + true.extra["first_success"]

    def test_only_the_search_problems_successes_count_as_its_first(self):
        from dataclasses import replace

        from rs_ocp.solvers.polish_search import Polishes

        p = trap()
        anything = replace(p, success_fn=lambda xs, us: True)   # another problem, whose criterion always holds
        start = np.full((HORIZON, 1), 15.0)
        with Polishes(p, None, 1) as polishes:
            other = polishes.run(start, 5, problem=anything)
            assert other.extra["first_success"] == 0 and polishes.first_success is None
            stuck = polishes.run(start, 5)   # on the stop: the trap's own criterion is never met
            assert not stuck.success and polishes.first_success is None
            assert polishes.done == other.iterations + stuck.iterations

    def test_nothing_to_release(self):
        p = trap()
        assert stop_release_polish(p, np.zeros((HORIZON, 1))) is None
        r = rs_ocp.solve(p, us_init=np.zeros((HORIZON, 1)), max_iter=1)
        assert np.abs(r.xs[:, 0]).max() < STOP - 0.1   # classical DDP reaches TARGET, off both stops
        out = rs_ocp.solvers.with_stop_release(p, r)
        why = "the trajectory reaches no joint stop to release"
        assert out.extra["stop_release"] == {"released": [], "improved": False, "skipped": why}
        assert np.array_equal(out.us, r.us)
        summary = rs_ocp.solvers.global_step_summary("stop_release", "the stop-release polish", r, out)
        assert summary == f"the stop-release polish: not run ({why})"

    def test_bad_input(self):
        with pytest.raises(ValueError, match="max_iter"):
            StopRelease(max_iter=0)
        with pytest.raises(ValueError, match="touch_tol"):
            StopRelease(touch_tol=-1.0)
        with pytest.raises(TypeError, match="stop_release"):
            DDPOptions(stop_release="yes")
        with pytest.raises(TypeError, match="joint stops"):
            stop_release_polish(problems.make("pendulum"), np.zeros((400, 1)))
        with pytest.raises(ValueError, match="start"):
            stop_release_polish(trap(), np.zeros((3, 1)))

    def test_a_smoothed_solve_ends_with_it(self):
        p = trap()
        options = DDPOptions(stop_release=StopRelease(max_iter=100))
        plain = rs_ocp.solve(p, smoothing=rs_ocp.Smoothing(samples=2), seed=0, max_iter=2, max_iter_per_level=1)
        r = rs_ocp.solve(p, smoothing=rs_ocp.Smoothing(samples=2), seed=0, max_iter=2, max_iter_per_level=1,
                         options=options)
        record = r.extra["stop_release"]
        assert record["improved"] and record["cost_before"] == plain.cost
        assert r.cost < plain.cost and r.iterations == plain.iterations + record["iterations"]
        assert "stop-release polish" in r.message
        # the smoothed solve never met the criterion: its first success is the polish's, counted after it
        assert plain.extra["first_success"] is None and record["first_success"] is not None
        assert r.extra["first_success"] == plain.iterations + record["first_success"]

    @pytest.mark.parametrize("last", ["control_scaling", "stop_release"])
    def test_a_verbose_solve_reports_each_global_step(self, capsys, last):
        """A line as each step starts and one as it ends; the time shift cannot leave the trap (constant
        controls shifted are the same controls), the last step does."""
        p = trap()
        steps = {"time_shift": True, last: StopRelease(max_iter=100) if last == "stop_release" else True}
        r = rs_ocp.solve(p, smoothing=rs_ocp.Smoothing(samples=2), seed=0, max_iter=2, max_iter_per_level=1,
                         options=DDPOptions(**steps), verbose=True)
        lines = capsys.readouterr().out.splitlines()
        labels = {"time_shift": "the time-shift search", "control_scaling": "the control-scaling search",
                  "stop_release": "the stop-release polish"}
        for name in steps:
            label, record = labels[name], r.extra[name]
            started = [k for k, line in enumerate(lines) if line.startswith(f"{label}: classical DDP")]
            ended = [k for k, line in enumerate(lines)
                     if line.startswith(f"{label}: {record['iterations']} iterations")]
            assert len(started) == len(ended) == 1 and started[0] + 1 == ended[0], (label, lines)
        assert r.extra["time_shift"]["improved"] is False and r.extra[last]["improved"]
        assert lines[-3].endswith("true cost 4 -> 4, the solve's own trajectory kept")
        assert lines[-1].endswith(f"true cost 4 -> {r.cost:.6g}, its trajectory taken") and r.cost < 1e-6

    def test_a_solve_without_joint_stops_keeps_its_result(self):
        p = problems.make("pendulum", horizon=40)
        r = rs_ocp.solve(p, smoothing=rs_ocp.Smoothing(samples=2), seed=0, max_iter=3,
                         options=DDPOptions(stop_release=True))
        why = "the dynamics have no joint stops"
        assert r.extra["stop_release"] == {"released": [], "improved": False, "skipped": why}
        assert np.isfinite(r.cost)
        summary = rs_ocp.solvers.global_step_summary("stop_release", "the stop-release polish", r, r)
        assert summary == f"the stop-release polish: not run ({why})"
