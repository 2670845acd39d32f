"""The time-shift polish (rs_ocp.solvers.time_shift): the shifted controls, and the quadrotor's lift-off moved
earlier to the closed-form optimum, which classical DDP alone cannot do."""

import dataclasses

import numpy as np
import pytest

import problems
import rs_ocp
from problems.quadrotor import vertical_optimum
from rs_ocp.solvers.time_shift import GOLDEN, _golden_section


def test_shift_controls_advances_and_delays_with_the_end_controls_repeated():
    us = np.arange(12.0).reshape(6, 2)
    assert np.array_equal(rs_ocp.shift_controls(us, 0), us)
    ahead = rs_ocp.shift_controls(us, 2)
    assert np.array_equal(ahead[:4], us[2:]) and np.array_equal(ahead[4:], [us[-1], us[-1]])
    behind = rs_ocp.shift_controls(us, -3)
    assert np.array_equal(behind[:3], [us[0]] * 3) and np.array_equal(behind[3:], us[:3])


@pytest.mark.parametrize("shift", [6, -6, 2.0, True])
def test_shift_controls_refuses_a_shift_out_of_range_or_not_an_integer(shift):
    with pytest.raises(ValueError, match="shift must be an integer"):
        rs_ocp.shift_controls(np.zeros((6, 2)), shift)


def _lift_off(problem, xs) -> float:
    return float(np.argmax(xs[:, 2] - xs[0, 2] > 1e-3) * problem.dt)


def test_the_shift_search_moves_a_late_lift_off_to_the_closed_form_optimum():
    problem = problems.make("quadrotor-takeoff")
    best = vertical_optimum(problem)   # lift-off at 1.24 s, true cost 0.312023
    lift_off = _lift_off(problem, problem.rollout(best["us"]))
    late = rs_ocp.shift_controls(best["us"], -12)
    local = rs_ocp.solve(problem, us_init=late, max_iter=50, threads=1)
    assert local.cost > 1.05 * best["cost"]   # classical DDP cannot move the lift-off earlier
    assert _lift_off(problem, local.xs) >= lift_off + 12 * problem.dt - 1e-9
    result = rs_ocp.time_shift_polish(problem, late, threads=1)
    assert result.success
    assert result.cost == pytest.approx(best["cost"], rel=1e-4)
    assert _lift_off(problem, result.xs) == pytest.approx(lift_off)
    shift = result.extra["time_shift"]
    assert shift["shift"] == 12
    assert shift["iterations"] == sum(c["iterations"] for c in shift["candidates"])
    assert {c["shift"] for c in shift["candidates"]} >= {0, 11, 12, 13}


def test_the_golden_section_finds_the_same_shift_in_fewer_polishes_and_counts_the_first_success():
    problem = problems.make("quadrotor-takeoff")
    best = vertical_optimum(problem)
    late = rs_ocp.shift_controls(best["us"], -12)
    result = rs_ocp.time_shift_polish(problem, late, threads=1, search="golden", step=2)
    shift = result.extra["time_shift"]
    assert shift["search"] == "golden" and shift["shift"] == 12
    assert result.cost == pytest.approx(best["cost"], rel=1e-4)
    assert len(shift["candidates"]) <= 10   # the grid polishes 23 shifts for the same answer
    candidates = shift["candidates"]
    first = next(k for k, c in enumerate(candidates) if c["first_success"] is not None)
    before = sum(c["iterations"] for c in candidates[:first])
    assert shift["first_success"] == before + candidates[first]["first_success"]


@pytest.mark.parametrize("seed", range(20))
def test_the_golden_section_brackets_the_minimum_of_one_valley_within_its_width(seed):
    rng = np.random.default_rng(seed)
    low = int(rng.integers(-30, 0))
    high = low + int(rng.integers(5, 200))
    width = int(rng.integers(1, 12))
    valley, power = int(rng.integers(low, high + 1)), float(rng.uniform(0.5, 3.0))
    calls = []

    def polish(shifts):
        calls.extend(s for s in shifts if s not in calls and low <= s <= high)

    def key(s):
        return abs(s - valley) ** power

    _golden_section(low, high, width, polish, key)
    found = min(calls, key=key) if calls else low
    assert abs(found - valley) <= width
    assert len(calls) <= np.ceil(np.log(max(high - low, 1) / width) / np.log(1 / GOLDEN)) + 3


@pytest.mark.parametrize("low, high", [(0, 1), (0, 2), (0, 3), (0, 4), (-3, 5)])
@pytest.mark.parametrize("valley", ["left", "right"])
def test_the_golden_section_ends_on_narrow_brackets_at_a_width_of_one(low, high, valley):
    calls = []
    target = low if valley == "left" else high

    def polish(shifts):
        calls.extend(s for s in shifts if s not in calls and low <= s <= high)

    _golden_section(low, high, 1, polish, lambda s: abs(s - target))   # once looped forever on (0, 2)
    assert high - low <= 1 or target in calls


@pytest.mark.parametrize("kwargs, match", [(dict(shifts=(5, 2)), "low <= high"),
                                           (dict(shifts=(0, 10_000)), r"shifts\[1\]"),
                                           (dict(step=0), "step"),
                                           (dict(max_iter=0), "max_iter"), (dict(scan_iter=0), "scan_iter"),
                                           (dict(search="binary"), "search")])
def test_time_shift_polish_names_bad_arguments(kwargs, match):
    problem = problems.make("pendulum-friction")
    with pytest.raises(ValueError, match=match):
        rs_ocp.time_shift_polish(problem, np.zeros((problem.horizon, problem.nu)), **kwargs)


def test_time_shift_polish_refuses_controls_of_the_wrong_shape_and_options_of_another_method():
    problem = problems.make("pendulum-friction")
    with pytest.raises(ValueError, match="start"):
        rs_ocp.time_shift_polish(problem, np.zeros((problem.horizon + 1, problem.nu)))
    with pytest.raises(TypeError, match="options"):
        rs_ocp.time_shift_polish(problem, np.zeros((problem.horizon, problem.nu)), options=rs_ocp.IpoptOptions())


def test_a_smoothed_solve_with_the_time_shift_ends_at_the_quadrotor_optimum_and_counts_the_search():
    problem = problems.make("quadrotor-takeoff")
    options = rs_ocp.DDPOptions(time_shift=True)
    plain = rs_ocp.solve(problem, smoothing=rs_ocp.Smoothing(4), seed=3, max_iter=20, threads=1,
                         options=rs_ocp.DDPOptions())
    result = rs_ocp.solve(problem, smoothing=rs_ocp.Smoothing(4), seed=3, max_iter=20, threads=1, options=options)
    search = result.extra["time_shift"]
    assert search["improved"] and search["cost_before"] == plain.cost
    assert result.extra["returned"] == f"the time-shift polish (controls shifted {search['shift']} nodes)"
    assert result.success and result.cost < 1.02 * vertical_optimum(problem)["cost"] < plain.cost
    assert result.iterations == plain.iterations + search["iterations"]
    untimed = [dataclasses.replace(r, time=0.0) for r in result.history]
    assert untimed[:len(plain.history)] == [dataclasses.replace(r, time=0.0) for r in plain.history]
    assert len(result.history) > len(plain.history)
    assert {r.eps for r in result.history[len(plain.history):]} == {0.0}
    assert result.dynamics_evals > plain.dynamics_evals and result.wall_time > plain.wall_time
    # the chosen polish's records come after the other shifts' polishes (of 20 and more): cumulative counts
    first_polish = result.history[len(plain.history)]
    assert first_polish.dynamics_evals > plain.dynamics_evals + search["dynamics_evals"] // 2
    assert result.history[-1].dynamics_evals <= result.dynamics_evals
    assert plain.wall_time < first_polish.time <= result.history[-1].time <= result.wall_time
    np.testing.assert_array_equal(result.xs, problem.rollout(result.us))
    assert result.extra["first_success"] is not None and result.extra["first_success"] <= result.iterations


def test_the_quadrotor_defaults_take_off_within_5_percent_of_the_optimum_in_at_most_60_iterations():
    problem = problems.make("quadrotor-takeoff")
    assert problem.defaults.ddp.options.time_shift_settings.search == "golden"
    result = rs_ocp.solve(problem, smoothing=rs_ocp.Smoothing(), seed=3, threads=1)   # a tuning seed
    assert result.success and result.cost < 1.05 * vertical_optimum(problem)["cost"]
    assert result.iterations <= 60
    assert result.extra["first_success"] < result.iterations


def test_time_shift_must_be_a_bool_or_settings_and_the_settings_are_checked():
    with pytest.raises(TypeError, match="time_shift"):
        rs_ocp.DDPOptions(time_shift=1)
    assert rs_ocp.DDPOptions(time_shift=True).time_shift_settings == rs_ocp.TimeShift()
    assert rs_ocp.DDPOptions().time_shift_settings is None
    with pytest.raises(ValueError, match="search"):
        rs_ocp.TimeShift("random")
    with pytest.raises(ValueError, match="scan_iter"):
        rs_ocp.TimeShift(scan_iter=0)
