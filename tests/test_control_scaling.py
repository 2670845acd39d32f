"""The control-scaling search (rs_ocp.solvers.control_scaling): one control's amplitude scaled, each candidate
polished by classical DDP on the true problem; its settings, its record, and its place in a solve."""

import dataclasses

import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp.solvers.control_scaling import with_control_scaling


@pytest.fixture(scope="module")
def swing():
    """pendulum-friction and an RDDP solution of it (seed 0: success, true cost 0.128008)."""
    problem = problems.make("pendulum-friction")
    return problem, rs_ocp.solve(problem, smoothing=rs_ocp.Smoothing(), seed=0, threads=1)


def test_scale_controls_scales_one_channel_and_keeps_the_bounds():
    us = np.array([[1.0, -2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(rs_ocp.scale_controls(us, 1, 0.5), [[1.0, -1.0], [3.0, 2.0]])
    np.testing.assert_array_equal(rs_ocp.scale_controls(us, 0, 2.0, upper=np.array([5.0, 5.0])),
                                  [[2.0, -2.0], [5.0, 4.0]])
    np.testing.assert_array_equal(us, [[1.0, -2.0], [3.0, 4.0]])   # not changed in place
    for channel in (2, -1, 1.0, True):
        with pytest.raises(ValueError, match="channel"):
            rs_ocp.scale_controls(us, channel, 0.5)
    for factor in (-0.5, np.nan, np.inf):
        with pytest.raises(ValueError, match="factor"):
            rs_ocp.scale_controls(us, 0, factor)
    with pytest.raises(ValueError, match="shape"):
        rs_ocp.scale_controls(us[0], 0, 0.5)


def test_the_settings_are_checked():
    for scales in ((), (1.0,), (-0.5,), (np.nan,), (True,), 0.5):
        with pytest.raises(ValueError, match="scales"):
            rs_ocp.ControlScaling(scales=scales)
    with pytest.raises(ValueError, match="rounds"):
        rs_ocp.ControlScaling(rounds=0)
    with pytest.raises(ValueError, match="max_iter"):
        rs_ocp.ControlScaling(max_iter=0)
    with pytest.raises(TypeError, match="control_scaling"):
        rs_ocp.DDPOptions(control_scaling=1)
    assert rs_ocp.DDPOptions(control_scaling=True).control_scaling_settings == rs_ocp.ControlScaling()
    assert rs_ocp.DDPOptions().control_scaling_settings is None
    assert rs_ocp.ControlScaling(scales=[0, 0.5]).scales == (0.0, 0.5)


def test_the_search_takes_an_over_scaled_swing_up_back_to_the_optimum(swing):
    """1.6 times a swing-up: classical DDP from there ends in another local optimum (true cost 0.237); the
    factor 0.625 takes the controls back to the swing-up's, whose polish ends at the best known."""
    problem, found = swing
    best_known = problems.BEST_KNOWN["pendulum-friction"][0]
    start = 1.6 * found.us
    plain = rs_ocp.solve(problem, "ddp", us_init=start, max_iter=100, threads=1)
    result = rs_ocp.control_scaling_polish(problem, start, scales=(0.0, 0.625), max_iter=100, threads=1)
    search = result.extra["control_scaling"]
    assert plain.cost > 1.5 * best_known
    assert result.success and result.cost < 1.001 * best_known
    assert search["chosen"]["factor"] == 0.625 and search["chosen"]["channel"] == 0
    assert len(search["candidates"]) == 2 * search["rounds"] and 1 <= search["rounds"] <= 3
    assert [c["factor"] for c in search["candidates"][:2]] == [0.0, 0.625]
    assert result.cost == min(c["cost"] for c in search["candidates"] if c["success"])
    assert search["iterations"] == sum(c["iterations"] for c in search["candidates"])
    assert search["first_success"] is not None and search["first_success"] <= search["iterations"]
    np.testing.assert_array_equal(result.xs, problem.rollout(result.us))


def test_in_a_solve_the_search_comes_last_and_is_counted(swing, tmp_path):
    """RDDP's swing-up, its time-shift search, then the control-scaling search: the scaled candidate's polish
    ranks before the time shift's trajectory, which the Result then ends with; iterations, evaluations and
    history count both searches, the history numbered on without gaps (the convergence figure draws it)."""
    problem, plain = swing
    scaling = rs_ocp.ControlScaling(scales=(0.0, 0.5), rounds=2, max_iter=20)
    shifted = rs_ocp.solve(problem, smoothing=rs_ocp.Smoothing(), seed=0, threads=1,
                           options=rs_ocp.DDPOptions(time_shift=rs_ocp.TimeShift("golden", scan_iter=5)))
    result = rs_ocp.solve(problem, smoothing=rs_ocp.Smoothing(), seed=0, threads=1,
                          options=rs_ocp.DDPOptions(time_shift=rs_ocp.TimeShift("golden", scan_iter=5),
                                                    control_scaling=scaling))
    search = result.extra["control_scaling"]
    assert dict(result.extra["time_shift"], wall_time=0) == dict(shifted.extra["time_shift"], wall_time=0)
    assert search["improved"] and search["cost_before"] == shifted.cost and result.cost < shifted.cost
    assert result.success and result.extra["returned"].startswith("the control-scaling polish (")
    assert result.iterations == shifted.iterations + search["iterations"] > shifted.iterations > plain.iterations
    assert result.dynamics_evals == shifted.dynamics_evals + search["dynamics_evals"]
    untimed = [dataclasses.replace(r, time=0.0) for r in result.history]
    assert untimed[:len(shifted.history)] == [dataclasses.replace(r, time=0.0) for r in shifted.history]
    assert {r.eps for r in result.history[len(shifted.history):]} == {0.0}
    assert [r.iteration for r in result.history] == list(range(len(result.history)))
    assert len(result.sub_problem_starts()) == len(shifted.sub_problem_starts()) + 1
    np.testing.assert_array_equal(result.xs, problem.rollout(result.us))
    rs_ocp.plotting.convergence([result], path=tmp_path / "convergence.png")
    assert (tmp_path / "convergence.png").stat().st_size > 0


def test_a_search_whose_candidates_rank_no_better_leaves_the_trajectory(swing):
    """The factor 0 takes the swing-up to zero torque, where the hanging pendulum's gradient is zero: its polish
    stays there (true cost 8) and ranks after the solve's own trajectory, which the Result keeps."""
    problem, found = swing
    options = rs_ocp.DDPOptions(control_scaling=rs_ocp.ControlScaling(scales=(0.0,), rounds=2, max_iter=20))
    result = with_control_scaling(problem, found, options, threads=1)
    search = result.extra["control_scaling"]
    assert not search["improved"] and search["rounds"] == 1 and len(search["candidates"]) == 1
    assert search["candidates"][0]["cost"] == pytest.approx(8.0) and not search["candidates"][0]["success"]
    np.testing.assert_array_equal(result.us, found.us)
    assert result.cost == found.cost and result.history == found.history and result.status == found.status
    assert result.iterations == found.iterations + search["iterations"]
    assert "no candidate ranks before" in result.message


def test_both_hoppers_end_their_rddp_with_the_time_shift_and_then_the_control_scaling_search():
    for name in ("solo-leg-jump", "solo-leg-jump-heavy"):
        options = problems.make(name).defaults.ddp.options
        assert options.time_shift_settings == rs_ocp.TimeShift()
        assert options.control_scaling_settings == rs_ocp.ControlScaling()
