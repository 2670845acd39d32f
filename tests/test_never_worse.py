"""A solve never returns controls worse than its start without saying so, and its steps do not blow the true
motion up; defaults derived for a user's problem back off a first noise that by itself blows the system up."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

import rs_ocp
from rs_ocp import Smoothing, solve

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import untuned_problems  # noqa: E402


def blowing_up(true_growth=1e3):
    """The stiff cart-pole with friction on the pole (60 nodes) under a first noise of 2000 N, 30 times the
    derived one: RDDP's steps fly the cart off."""
    problem = untuned_problems.cartpole_stiff(horizon=60)
    schedule = dataclasses.replace(problem.defaults.schedule, eps0=2000.0, eps_min=2.0)
    return solve(problem, smoothing=Smoothing(4), schedule=schedule, seed=0, max_iter=60,
                 options=rs_ocp.DDPOptions(true_growth=true_growth)), problem


@pytest.mark.parametrize("true_growth", [1e3, float("inf")])
def test_a_blown_up_solve_returns_its_best_true_iterate_as_diverged(true_growth):
    """Its last iterate costs more than the start (10 times or more): the Result holds the best true iterate
    it rolled out, the lowest of the start's and every recorded iterate's true cost, with finite controls,
    status diverged and a message that says which iterate it is."""
    result, problem = blowing_up(true_growth)
    start = problem.true_cost(problem.initial_controls())
    assert result.extra["start_cost"] == start
    assert result.status == "diverged" and "the best true iterate seen is returned" in result.message
    last = float(result.message.split("the last iterate's true cost ")[1].split(" ")[0])
    assert last > 2 * start
    assert np.all(np.isfinite(result.us)) and result.cost <= start
    assert result.cost == pytest.approx(min([start] + [h.true_cost for h in result.history]), rel=1e-12)
    assert result.cost == problem.true_cost(result.us)
    assert result.extra["returned"] != "the last iterate"


def test_steps_that_multiply_the_true_cost_are_refused():
    """Without the growth limit RDDP accepts steps whose true cost is 1e3 times its sub-problem's start; with
    it (the default, true_growth = 1e3) none is accepted beyond that."""
    free, problem = blowing_up(float("inf"))
    limited, _ = blowing_up()
    start = problem.true_cost(problem.initial_controls())

    def worst_jump(result):   # the largest accepted true cost over that of the controls its sub-problem began at
        jumps, level_start, level, previous = [], start, 0, start
        for h in result.history:
            if h.level != level:
                level, level_start = h.level, previous
            if h.step > 0:
                jumps.append(h.true_cost / level_start)
            previous = h.true_cost
        return max(jumps)

    assert worst_jump(free) > 1e3
    assert worst_jump(limited) <= 1e3 * (1 + 1e-12)


def test_a_solve_that_improves_returns_its_last_iterate():
    problem = untuned_problems.block_coulomb()
    result = solve(problem, smoothing=Smoothing(), seed=0)
    assert result.success and result.extra["returned"] == "the last iterate"
    assert result.cost < result.extra["start_cost"] and result.status != "diverged"


def test_derived_defaults_back_off_a_first_noise_that_blows_the_system_up():
    """The stiff cart-pole's rule gives 2028 N of first noise; rollouts under it cost up to 1.5e4 times the
    start, so it is halved until they cost at most 10 times (63 N), and the record says so."""
    d = untuned_problems.cartpole_stiff().defaults
    probes = d.derivation["probes"]
    assert d.derivation["eps0_rule_value"] == pytest.approx(probes[0]["eps"])
    assert [p["passed"] for p in probes] == [False] * (len(probes) - 1) + [True]
    assert probes[0]["worst_cost_ratio"] > 10 and probes[-1]["worst_cost_ratio"] <= 10
    assert d.schedule.eps0 == pytest.approx(probes[0]["eps"] / 2 ** (len(probes) - 1))
    result = solve(untuned_problems.cartpole_stiff(horizon=20), max_iter=1)
    assert result.extra["defaults"]["derivation"]["probes"]


def test_the_regularisation_rises_on_a_refused_step_and_falls_on_a_taken_one():
    """Levenberg-Marquardt on Q_uu, as DDPOptions says: each sub-problem starts at reg_init; a refused step
    multiplies reg by reg_factor (at least to 1e-9, at most reg_max), a taken one divides it (at least to
    reg_min). The bounded pendulum (seed 1) refuses steps and takes the next ones in the same sub-problem; its
    Gauss-Newton Q_uu never needs a raise."""
    result = solve(untuned_problems.pendulum_bounded(), smoothing=Smoothing(), seed=1)
    o = rs_ocp.DDPOptions()
    previous, level = None, None
    for h in result.history:
        start = o.reg_init if h.level != level else previous
        if h.step > 0:
            assert h.reg == max(start / o.reg_factor, o.reg_min)
        else:
            assert h.reg == min(max(start * o.reg_factor, 1e-9), o.reg_max)
        previous, level = h.reg, h.level
    history = result.history
    assert any(a.level == b.level and a.step == 0 and b.step > 0 for a, b in zip(history, history[1:]))
