"""Multi-start solves (solve(..., starts=K)): seeds, the start returned, workers, first success, refusals."""

import dataclasses

import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp.multistart import STATUS_NOT_RUN, best_start, start_seed
from rs_ocp.result import Result
from rs_ocp.runs import Run
from tests.conftest import lq_problem

SMOOTHED = dict(smoothing=rs_ocp.Smoothing(), max_iter=40)


@pytest.fixture(scope="module")
def pendulum():
    return problems.make("pendulum-friction")


@pytest.fixture(scope="module")
def four_starts(pendulum):
    return rs_ocp.solve(pendulum, seed=3, starts=4, **SMOOTHED)


def test_start_seeds_are_the_seed_then_spawned_ones_independent_of_the_count():
    seeds = [start_seed(7, k) for k in range(6)]
    assert seeds[0] == 7 and len(set(seeds)) == 6
    assert [start_seed(7, k) for k in range(3)] == seeds[:3]       # K does not change the first starts' seeds
    assert start_seed(8, 1) != seeds[1] and start_seed(None, 2) is None


def _result(success, cost):
    return Result(problem="p", method="ddp", smoothing="adaptive", samples=4, seed=0, status="converged",
                  success=success, message="", cost=cost, xs=np.zeros((2, 1)), us=np.zeros((1, 1)), iterations=1,
                  dynamics_evals=1, jacobian_evals=1, wall_time=0.0)


def test_the_start_returned_is_the_cheapest_success_else_the_cheapest():
    assert best_start([_result(False, 0.1), _result(True, 5.0), _result(True, 3.0)]) == 2
    assert best_start([_result(False, np.nan), _result(False, 2.0), _result(False, 1.0)]) == 2
    assert best_start([_result(True, 1.0), _result(True, 1.0)]) == 0           # a tie: the lower index
    assert best_start([_result(False, np.nan), _result(False, np.inf)]) == 0


def test_every_start_is_recorded_and_start_zero_is_the_single_solve(pendulum, four_starts):
    single = rs_ocp.solve(pendulum, seed=3, **SMOOTHED)
    starts = four_starts.extra["starts"]
    assert [s["start"] for s in starts] == [0, 1, 2, 3]
    assert [s["seed"] for s in starts] == [start_seed(3, k) for k in range(4)]
    assert starts[0]["cost"] == single.cost and starts[0]["iterations"] == single.iterations
    chosen = four_starts.extra["start"]
    entries = [_result(s["success"], s["cost"]) for s in starts]
    assert chosen == best_start(entries) and four_starts.cost == starts[chosen]["cost"]
    assert four_starts.cost <= single.cost and four_starts.seed == 3
    assert len({s["cost"] for s in starts}) == 4               # independent noise streams: four solves


def test_the_same_seed_gives_the_same_result_in_this_process_and_on_two_workers(pendulum, four_starts):
    on_pool = rs_ocp.solve(pendulum, seed=3, starts=4, workers=2, **SMOOTHED)
    np.testing.assert_array_equal(on_pool.us, four_starts.us)
    assert on_pool.cost == four_starts.cost and on_pool.extra["start"] == four_starts.extra["start"]
    strip = [{k: v for k, v in s.items() if k != "wall_time"} for s in on_pool.extra["starts"]]
    assert strip == [{k: v for k, v in s.items() if k != "wall_time"} for s in four_starts.extra["starts"]]
    untimed = [dataclasses.replace(r, time=0.0) for r in on_pool.history]
    assert untimed == [dataclasses.replace(r, time=0.0) for r in four_starts.history]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_verbose_multi_start_prints_a_line_per_start_as_it_ends(pendulum, four_starts, capsys, workers):
    res = rs_ocp.solve(pendulum, seed=3, starts=4, workers=workers, verbose=True, **SMOOTHED)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4 and not any("iter" in line.split()[:1] for line in lines)   # no iteration table
    for n, line in enumerate(lines, 1):
        k = int(line.split()[1])
        start = res.extra["starts"][k]
        assert line.startswith(f"start {k} (seed {start['seed']}): success={start['success']} "
                               f"true cost={start['cost']:.6g} iterations={start['iterations']} ")
        assert f"; {n} of 4 starts done" in line
    order = [int(line.split()[1]) for line in lines]   # the starts, in the order they ended
    assert sorted(order) == [0, 1, 2, 3]
    if workers == 1:   # one after another, in their order
        assert order == [0, 1, 2, 3]

    def untimed(outcomes):
        return [{key: value for key, value in o.items() if key != "wall_time"} for o in outcomes]

    assert untimed(res.extra["starts"]) == untimed(four_starts.extra["starts"])   # verbose changes nothing else


def test_first_success_in_this_process_runs_no_start_after_the_first_that_succeeds(pendulum):
    res = rs_ocp.solve(pendulum, seed=3, starts=4, first_success=True, **SMOOTHED)
    starts = res.extra["starts"]
    first = next(k for k, s in enumerate(starts) if s.get("success"))
    assert all(s["status"] == STATUS_NOT_RUN for s in starts[first + 1:])
    assert all(not s["success"] for s in starts[:first]) and res.success and res.extra["first_success_mode"]


def test_first_success_on_workers_stops_the_starts_in_flight(pendulum):
    res = rs_ocp.solve(pendulum, seed=3, starts=6, workers=2, first_success=True, **SMOOTHED)
    statuses = [s["status"] for s in res.extra["starts"]]
    assert res.success and STATUS_NOT_RUN in statuses     # six starts on two workers: some never started


def test_first_success_iterations_are_those_after_which_the_true_rollout_first_meets_the_criterion(pendulum):
    res = rs_ocp.solve(pendulum, seed=3, **SMOOTHED)
    k = res.extra["first_success"]
    assert res.success and 0 < k <= res.iterations
    # the same solve cut after k - 1 and after k iterations (its iterates are the same up to the cut)
    before = rs_ocp.solve(pendulum, seed=3, smoothing=rs_ocp.Smoothing(), max_iter=k - 1)
    at = rs_ocp.solve(pendulum, seed=3, smoothing=rs_ocp.Smoothing(), max_iter=k)
    assert not before.success and at.success and before.extra["first_success"] is None


def test_a_multi_start_runs_in_compare_and_studies_as_a_run_field():
    one, four = Run.of("pendulum-friction", "v", 0), Run.of("pendulum-friction", "v", 0, starts=4)
    assert one != four
    with pytest.raises(ValueError, match="starts"):
        Run.of("pendulum-friction", "v", 0, schedule="none", starts=2)


@pytest.mark.parametrize("kwargs,name", [
    (dict(starts=0, smoothing=rs_ocp.Smoothing()), "starts"),
    (dict(starts=2), "starts=2"),                                         # no smoothing: the starts are equal
    (dict(workers=2, smoothing=rs_ocp.Smoothing()), "workers"),           # workers without starts
    (dict(first_success=True, smoothing=rs_ocp.Smoothing()), "first_success"),
    (dict(starts=2, workers=0, smoothing=rs_ocp.Smoothing()), "workers"),
])
def test_bad_multi_start_arguments_are_refused_by_name(pendulum, kwargs, name):
    with pytest.raises(ValueError, match=name):
        rs_ocp.solve(pendulum, **kwargs)


def test_workers_need_a_problem_a_worker_can_build_again(pendulum):
    handmade = lq_problem()
    assert handmade.origin is None and pendulum.origin == ("problems:make", (("name", "pendulum-friction"),))
    with pytest.raises(ValueError, match="problems.make"):
        rs_ocp.solve(handmade, smoothing=rs_ocp.Smoothing(), starts=2, workers=2)
    with pytest.raises(ValueError, match="callback"):
        rs_ocp.solve(pendulum, smoothing=rs_ocp.Smoothing(), starts=2, workers=2, callback=lambda r: False)


def test_the_origin_survives_the_copies_a_solve_makes(pendulum):
    assert pendulum.with_defaults().origin == pendulum.origin == pendulum.on_backend("reference").origin
    light = problems.make("pendulum-friction", friction=0.5)
    assert light.origin == ("problems:make", (("friction", 0.5), ("name", "pendulum-friction")))
    from rs_ocp.multistart import rebuilt
    assert rebuilt(light.origin).params["friction"] == 0.5
    assert dataclasses.replace(light).origin == light.origin
