"""The verified early stop of the contact solve (NCPDynamics.verify_every): PGS stopped once the exact solution
at its current modes meets every condition of the NCP changes no step that was exact without it, at arbitrary
states of every contact problem, and a PGS run in rounds is the same run as one uninterrupted (to rounding:
a restart recomputes the constraint velocities that PGS otherwise updates)."""

import numpy as np
import pytest

import problems
from rs_ocp.bench import contact_probe
from rs_ocp.dynamics import mode_system
from rs_ocp.dynamics.checks import random_rollout, random_state
from rs_ocp.dynamics.pinocchio_step import SEARCH_ROUND

CONTACT_PROBLEMS = ["pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift",
                    "quadrotor-takeoff", "solo-leg-jump"]


def _pair(name, backend):
    early = problems.make(name).on_backend(backend)
    full = problems.make(name).on_backend(backend)
    full.dynamics.configure_solver(verify_every=0)
    assert early.dynamics.verify_every > 0 and full.dynamics.verify_every == 0
    return early, full


def _states(problem, count, seed=0):
    """``count`` random (x, u) pairs off a random rollout (rs_ocp.dynamics.checks.random_state)."""
    xs, us = random_rollout(problem, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    return [random_state(problem, rng, xs, us) for _ in range(count)]


def _compare(early, full, pairs):
    """The steps with and without the early stop at (x, u) pairs held to each other; returns (steps stopped
    early, of them those whose modes differ)."""
    stopped = relabelled = 0
    for x, u in pairs:
        a, b = early.dynamics.backend.solution(x, u), full.dynamics.backend.solution(x, u)
        if a.iterations == b.iterations:     # not stopped early: the same PGS run (restarts round differently)
            assert a.modes == b.modes and a.polished == b.polished
            np.testing.assert_allclose(a.x_next, b.x_next, rtol=1e-12, atol=1e-13)
            continue
        stopped += 1
        assert a.polished and a.iterations < b.iterations and not a.converged
        if not b.polished:   # PGS's impulses at its cap without the early stop: nothing exact to agree with
            continue
        if a.modes == b.modes:   # the same mode system solved: the same step and Jacobians
            scale = 1.0 + np.abs(b.v_next).max()
            np.testing.assert_allclose(a.x_next, b.x_next, rtol=0, atol=1e-9 * scale)
            fa, fb = early.dynamics.linearize(x, u), full.dynamics.linearize(x, u)
            for ja, jb in zip(fa[1:], fb[1:]):
                np.testing.assert_allclose(ja, jb, rtol=0, atol=1e-7 * (1.0 + np.abs(jb).max()))
        else:   # another exact mode set: a contact at the stick/slip boundary, within the polish's tolerance
            relabelled += 1
            vel_tol = mode_system.tolerances(full.dynamics.tol, b.impulses)[1]
            np.testing.assert_allclose(a.velocities, b.velocities, rtol=0, atol=4 * vel_tol)
    return stopped, relabelled


@pytest.mark.parametrize("name", CONTACT_PROBLEMS)
def test_early_stop_changes_no_exact_step_at_random_states(name):
    early, full = _pair(name, "compiled")
    stopped, relabelled = _compare(early, full, _states(early, 60))
    assert relabelled <= max(1, stopped // 10)


@pytest.mark.parametrize("backend", ["compiled", "reference"])
def test_early_stop_on_the_landed_quadrotor(backend):
    """Landed, under random thrusts (docs/performance.md's probe): steps are stopped early, and the exact ones
    do not change."""
    early, full = _pair("quadrotor-takeoff", backend)
    rng = np.random.default_rng(3)
    pairs, x = [], early.x0
    for k in range(150 if backend == "compiled" else 40):
        if k % 10 == 0:
            x = early.x0
        u = np.clip(2.45 * rng.standard_normal(4), 0.0, 5.0)
        pairs.append((x, u))
        x = full.dynamics.step(x, u)
    stopped, relabelled = _compare(early, full, pairs)
    assert stopped >= 3 and relabelled <= max(1, stopped // 10)


def _hopping_quadrotor(problem, nodes=30, seed=2):
    """(x, u) pairs of a quadrotor hopping on its feet: the smoothed rollout of zero thrust under the first noise
    level (eps0 = two hover thrusts), each node's M = 4 samples (their controls unclipped, as the smoothing
    draws them): the steps whose sliding feet the polish finds hardest."""
    eps = problem.defaults.schedule.eps0
    z = np.random.default_rng(seed).standard_normal((nodes, 4, problem.nu))
    us = np.zeros((nodes, problem.nu))
    xs, _ = problem.dynamics.backend.smoothed_rollout(problem.x0, us, z, eps, False, False, False)
    return [(xs[t], us[t] + eps * z[t, i]) for t in range(nodes) for i in range(4)]


def test_a_stalled_newton_hands_its_contradicting_iterate_to_the_search(monkeypatch):
    """Newton on a mode system whose sliding contact would have to pull (no root of |lambda_T| = mu lambda_N
    near) stops once its residual has not fallen for STALL_WINDOW iterations, and the search goes on with the
    mode sets that mend its iterate; the steps where that happened end exact, with impulses in their cones
    and complementarity (checked on the solution, not by the polish's own test)."""
    from tests.test_ncp_step import check_cone_and_complementarity

    problem = problems.make("quadrotor-takeoff").on_backend("reference")
    unsolved = []
    solve_modes = mode_system._solve_modes

    def recording(*args):
        out = solve_modes(*args)
        if isinstance(out, mode_system._Unsolved) and "stalls" in out.reason:
            pieces, lam_tol, vel_tol, modes = args[0], args[6], args[7], args[4]
            unsolved.append(any(r for piece in mode_system._violations(pieces, out.lam, out.c, modes, lam_tol,
                                                                     vel_tol) for r in piece))
        return out

    monkeypatch.setattr(mode_system, "_solve_modes", recording)
    stalled = exact = 0
    for x, u in _hopping_quadrotor(problem):
        before = len(unsolved)
        sol = problem.dynamics.solution(x, u)
        if len(unsolved) > before:
            stalled += 1
            exact += sol.polished
            if sol.polished:
                check_cone_and_complementarity(problem.dynamics, sol, tol=1e-6)
    assert stalled >= 3 and all(unsolved)   # only iterates that contradict their modes end a mode system
    assert exact >= 0.9 * stalled


def test_the_hopping_quadrotor_steps_agree_between_the_backends():
    """On the hardest steps (the quadrotor hopping under the first noise level), the compiled core's search
    (the stall exit, the repairs of a stalled iterate) is the reference's: the same exactness and modes, and
    next states to 1e-9, at all but a few steps between several solutions (both exact, other labels)."""
    fast = problems.make("quadrotor-takeoff")
    ref = fast.on_backend("reference")
    pairs = _hopping_quadrotor(fast, nodes=20)
    differ = 0
    for x, u in pairs:
        a, b = fast.dynamics.backend.solution(x, u), ref.dynamics.backend.solution(x, u)
        if a.polished != b.polished or a.modes != b.modes:
            differ += 1
            assert a.polished and b.polished   # a step exact on one backend and not on the other is a defect
            continue
        np.testing.assert_allclose(a.x_next, b.x_next, rtol=0, atol=1e-9 * (1.0 + np.abs(b.v_next).max()))
    assert differ <= len(pairs) // 20


@pytest.mark.parametrize("backend", ["compiled", "reference"])
def test_a_contact_at_rest_on_the_cone_boundary_sticks_with_finite_jacobians(backend):
    """cube-lift, the fingers holding the cube at rest with their impulses on the friction cone's boundary (a
    sample of an R-Ipopt iterate, seed 0): the compiled search once accepted three of them as sliding at slip
    speeds of 1e-17 (friction "against" a slip of rounding's sign), a singular mode system whose Jacobians
    were NaN in every entry, and Ipopt stopped on them. A sliding contact must slip faster than the velocity
    tolerance, as its label from PGS's impulses (identify) already said."""
    x = np.array([0.0006547896685204762, -0.0011939299171644159, 0.10054292820874396, -6.851073510343077e-18,
                  5.0784122370245135e-18, 5.885426365020859e-18, 1.0, 0.007769309548244029, 0.006445290587839204,
                  0.00016535381848205874, -5.367942007205855e-16, 3.2488723666399484e-16, 5.3707167871944866e-17])
    u = np.array([2.2642355233705302, -10.722591227514616, -17.24023303364064])
    problem = problems.make("cube-lift").on_backend(backend)
    sol = problem.dynamics.backend.solution(x, u)
    assert sol.polished and [m.value for modes in sol.modes for m in modes] == ["sticking"] * 4
    x_next, fx, fu = problem.dynamics.backend.linearize(x, u)
    assert np.all(np.isfinite(fx)) and np.all(np.isfinite(fu))
    other = problems.make("cube-lift").on_backend("reference" if backend == "compiled" else "compiled")
    for mine, theirs in zip((x_next, fx, fu), other.dynamics.backend.linearize(x, u)):
        np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-9)


# docs/performance.md's probe, step 223: the landed quadrotor, zero thrust, two feet sticking and two sliding
# at 4e-6 m/s
_SLOW_SLIDE_X = np.array([
    -2.5531415355800396e-05, -2.553141535580056e-05, 0.050077797255641945, 0.00025511566395588505,
    -0.0002551156639558857, -2.082642259061511e-19, 0.9999999349159958, 0.0015786956827635273,
    0.0015786956827635143, -0.00481502183242874, -0.03157391365527035, 0.0315739136552704, -3.469446951953614e-17])


@pytest.mark.parametrize("backend", ["compiled", "reference"])
def test_a_root_with_friction_along_the_slip_is_solved_again_against_it(backend, monkeypatch):
    """The sliding equations |lambda_T| = mu lambda_N, c_T x lambda_T = 0 have a root with friction along the
    slip beside the one against it. Newton from PGS's impulses of the early rounds lands on the wrong one here
    (friction along the slip, all four feet's tangential impulses mirrored), so the step ran PGS to its cap;
    started once more from that root with the frictions turned against their slip, it finds the step's
    solution at the round of the search: the same step as the polish at the cap, impulses in their cones,
    complementarity, friction against the slip (checked on the solution)."""
    from tests.test_ncp_step import check_cone_and_complementarity

    problem = problems.make("quadrotor-takeoff").on_backend(backend)
    u = np.zeros(problem.nu)
    sol = problem.dynamics.backend.solution(_SLOW_SLIDE_X, u)
    assert sol.polished and sol.iterations < problem.dynamics.max_iter
    assert [m.value for modes in sol.modes for m in modes] == ["sticking"] * 2 + ["sliding"] * 2
    check_cone_and_complementarity(problem.dynamics, sol, tol=1e-9)
    at_cap = problems.make("quadrotor-takeoff").on_backend(backend)
    at_cap.dynamics.configure_solver(verify_every=0)
    full = at_cap.dynamics.backend.solution(_SLOW_SLIDE_X, u)
    assert full.iterations >= at_cap.dynamics.max_iter and full.modes == sol.modes
    np.testing.assert_allclose(sol.x_next, full.x_next, rtol=0, atol=1e-12)
    if backend == "reference":   # without the second start (and ADMM's rescue), the step runs PGS to its cap
        from rs_ocp.dynamics.constraints import PointContact

        monkeypatch.setattr(PointContact, "against_slip", lambda self, lam, c, modes, vel_tol: None)
        again = problems.make("quadrotor-takeoff").on_backend(backend)
        again.dynamics.configure_solver(admm_polish=False)
        assert again.dynamics.backend.solution(_SLOW_SLIDE_X, u).iterations >= problem.dynamics.max_iter


@pytest.mark.parametrize("backend", ["compiled", "reference"])
def test_a_pgs_stop_judged_on_a_stale_sweep_is_not_taken(backend, monkeypatch):
    """solo-leg-jump, foot on the ground, knee beyond its limit (docs/performance.md's probe, step 23): the
    limit's row, last in the sweep, takes an impulse that drives the foot, first in it, into the ground.
    Pinocchio's PGS tests each block's conditions as it updates it, so it stops after that one sweep, the foot's
    impulse zero and the foot approaching at 2 cm/s, and no mode set is exact from there: the step must not
    take that stop (PGS goes on). Checked on the solution: exact, cone, complementarity, the foot loaded."""
    from tests.test_ncp_step import check_cone_and_complementarity

    x = np.array([0.31990356460959235, -0.0245550284793164, 0.0491100569586328, 0.0014237605469823514,
                  0.17798860827344137, -0.35597721654688264])
    u = np.array([1.4580206835369587, 2.2602583164499648])
    problem = problems.make("solo-leg-jump").on_backend(backend)
    sol = problem.dynamics.backend.solution(x, u)
    assert sol.polished
    check_cone_and_complementarity(problem.dynamics, sol, tol=1e-9)
    assert sol.impulses[2] > 1e-3 and sol.velocities[2] > -1e-7
    other = problems.make("solo-leg-jump").on_backend("reference" if backend == "compiled" else "compiled")
    np.testing.assert_allclose(sol.x_next, other.dynamics.backend.solution(x, u).x_next, rtol=0, atol=1e-12)
    if backend == "reference":   # taking PGS's stop, the step is PGS's impulses (a fallback), the foot unloaded
        monkeypatch.setattr(mode_system, "contradicted", lambda *args: False)
        taking = problems.make("solo-leg-jump").on_backend(backend)
        taking.dynamics.configure_solver(admm_polish=False)   # (ADMM's polish would mend that step)
        taken = taking.dynamics.backend.solution(x, u)
        assert not taken.polished and taken.impulses[2] == 0.0


def test_contact_probe_reports_the_cap_and_the_early_stops():
    problem = problems.make("quadrotor-takeoff")
    out = contact_probe(problem, steps=60, rounds=1)
    assert out["without"]["at_cap"] > 0 and out["with"]["at_cap"] < out["without"]["at_cap"]
    assert out["with"]["stopped_early"] > 0 and out["without"]["stopped_early"] == 0
    assert out["with"]["mean_iterations"] < out["without"]["mean_iterations"]
    assert out["velocity_change"] < 4e-7   # 4x the polish's velocity tolerance (1e3 x PGS's 1e-10)


def test_admm_polish_must_be_true_or_false():
    from rs_ocp import NCPDynamics

    dyn = problems.make("cube-lift").dynamics
    assert dyn.admm_polish is True
    for bad in (1, "yes", None):
        with pytest.raises(TypeError, match="admm_polish"):
            NCPDynamics(dyn.model, dyn.dt, admm_polish=bad)
    with pytest.raises(TypeError, match="admm_polish"):
        dyn.configure_solver(admm_polish="no")


def test_verify_every_must_be_a_nonnegative_integer():
    dyn = problems.make("cube-lift").dynamics
    with pytest.raises(ValueError, match="verify_every"):
        dyn.configure_solver(verify_every=-1)
    with pytest.raises(TypeError, match="verify_every"):
        dyn.configure_solver(verify_every=2.5)


def test_benchmark_contact_prints_the_probe(capsys):
    from rs_ocp.cli import main

    assert main(["benchmark", "quadrotor-takeoff", "--iterations", "0", "--rounds", "1", "--contact"]) == 0
    out = capsys.readouterr().out
    assert "the contact solve over 300 steps" in out and "with the early stop" in out and "at the cap" in out


@pytest.mark.parametrize("backend", ["compiled", "reference"])
def test_the_contact_counts_are_those_of_the_steps_solved(backend):
    """Backend.contact_counts grows by one step per contact solve, by one at_cap per step whose PGS ran to its
    iteration cap and by one fallback per step that kept PGS's impulses, as the steps' own reports say; on the
    hopping quadrotor with PGS uninterrupted (verify_every=0) some steps reach the cap."""
    problem = problems.make("quadrotor-takeoff").on_backend(backend)
    problem.dynamics.configure_solver(verify_every=0)
    pairs = _hopping_quadrotor(problem, nodes=10)
    before = problem.dynamics.backend.contact_counts()
    solutions = [problem.dynamics.backend.solution(x, u) for x, u in pairs]
    after = problem.dynamics.backend.contact_counts()
    cap = problem.dynamics.max_iter
    expected = (len(pairs), sum(s.iterations >= cap for s in solutions), sum(bool(s.fallback) for s in solutions))
    assert tuple(a - b for a, b in zip(after, before)) == expected
    assert expected[1] > 0
    assert problems.make("pendulum").dynamics.backend.contact_counts() is None   # no contact solve


def test_a_solve_reports_its_contact_solves_for_any_thread_count(tmp_path, capsys):
    """Result.extra["contact_solve"]: every step of the solve (the smoothed samples, the rollouts, the
    time-shift search's polishes), the same steps at the cap and fallbacks on 1 and 2 threads (2 threads try
    more step lengths at once, so make more steps), saved with the Result and printed by ``rs-ocp solve``."""
    import rs_ocp
    from rs_ocp.cli import main

    problem = problems.make("quadrotor-takeoff")
    one, two = (rs_ocp.solve(problem, smoothing=rs_ocp.Smoothing(), seed=0, threads=t) for t in (1, 2))
    a, b = one.extra["contact_solve"], two.extra["contact_solve"]
    first = one.extra["sub_problems"][0]["iterations"]
    assert a["steps"] >= problem.horizon * 4 * first          # at least the smoothed rollouts' samples
    assert b["steps"] >= a["steps"] and (a["at_cap"], a["fallbacks"]) == (b["at_cap"], b["fallbacks"])
    one.save(tmp_path / "one")
    assert rs_ocp.Result.load(tmp_path / "one").extra["contact_solve"] == a
    assert "contact_solve" not in rs_ocp.solve(problems.make("pendulum"), max_iter=2).extra
    main(["solve", "quadrotor-takeoff", "--smoothing", "adaptive", "--seed", "0", "--threads", "1", "--quiet",
          "--out", str(tmp_path / "cli")])
    line = f"contact solve: {a['at_cap']} of {a['steps']} steps ran PGS to its iteration cap, {a['fallbacks']} kept"
    assert rs_ocp.Result.load(tmp_path / "cli").extra["contact_solve"] == a     # the same solve
    assert (line in capsys.readouterr().out) == bool(a["at_cap"] or a["fallbacks"])


def test_steps_pgs_leaves_without_exact_modes_are_polished_from_admm():
    """Where the polish finds no exact mode set from PGS's impulses after SEARCH_ROUND rounds (the hopping
    quadrotor's sliding feet), Pinocchio's ADMM is run and the polish tried from its impulses: on these steps
    most become exact, and every one that does satisfies the cones and complementarity (checked on the
    solution), on both backends alike; the others keep PGS's impulses as before, and fewer steps run PGS to its
    cap. A step PGS's polish made exact keeps its solution (bit for bit where it was exact before ADMM's round)."""
    from tests.test_ncp_step import check_cone_and_complementarity

    import rs_ocp

    fast = problems.make("quadrotor-takeoff")
    ref = fast.on_backend("reference")
    eps, pairs = fast.defaults.schedule.eps0, []
    for iterations in (1, 3):   # the samples of RDDP's first iterations, where the drone hops on its feet
        us = rs_ocp.solve(fast, smoothing=rs_ocp.Smoothing(), seed=0, max_iter=iterations, threads=1,
                          options=rs_ocp.DDPOptions(time_shift=False)).us
        z = np.random.default_rng(100 + iterations).standard_normal((fast.horizon, 4, fast.nu))
        xs, _ = fast.dynamics.backend.smoothed_rollout(fast.x0, us, z, eps, False, False, False)
        pairs += [(xs[t], us[t] + eps * z[t, i]) for t in range(fast.horizon) for i in range(4)]
    with_admm = [ref.dynamics.backend.solution(x, u) for x, u in pairs]
    compiled = [fast.dynamics.backend.solution(x, u) for x, u in pairs]
    for problem in (ref, fast):
        problem.dynamics.configure_solver(admm_polish=False)
    pgs_only = [ref.dynamics.backend.solution(x, u) for x, u in pairs]
    assert [bool(fast.dynamics.backend.solution(x, u).fallback) for x, u in pairs] == \
        [bool(a.fallback) for a in pgs_only]   # off on the compiled backend too
    assert all(s.polished == (not s.fallback) for s in compiled + with_admm + pgs_only)   # exact, or why not
    rescued = [i for i, (a, b) in enumerate(zip(pgs_only, with_admm)) if a.fallback and not b.fallback]
    left = sum(bool(b.fallback) for b in with_admm)
    assert len(rescued) > left, (len(rescued), left)
    for i in rescued:
        check_cone_and_complementarity(ref.dynamics, with_admm[i], tol=1e-9)
        assert compiled[i].polished and compiled[i].modes == with_admm[i].modes
        np.testing.assert_allclose(compiled[i].x_next, with_admm[i].x_next, rtol=0,
                                   atol=1e-9 * (1.0 + np.abs(with_admm[i].v_next).max()))
    rescue_round = SEARCH_ROUND * ref.dynamics.verify_every   # where ADMM is tried, before PGS's cap
    cap = ref.dynamics.max_iter
    for a, b in zip(pgs_only, with_admm):   # a step PGS's polish made exact: untouched, or the same solution
        if not a.fallback and a.iterations <= rescue_round:
            np.testing.assert_array_equal(a.x_next, b.x_next)
        elif not a.fallback:   # exact at PGS's later rounds or its cap; ADMM's rescue found it at rescue_round
            assert b.iterations <= a.iterations   # (a contact without impulse or speed may be labelled otherwise)
            np.testing.assert_allclose(b.x_next, a.x_next, rtol=0, atol=1e-12 * (1.0 + np.abs(a.v_next).max()))
    at_cap = [sum(s.iterations >= cap for s in run) for run in (pgs_only, with_admm)]
    assert at_cap[1] < at_cap[0], at_cap   # the steps ADMM rescues end at its round, not at PGS's cap
