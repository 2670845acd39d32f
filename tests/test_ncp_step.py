"""The NCP time step against physics with analytic answers, and its Jacobians against finite differences."""

import numpy as np
import pinocchio as pin
import pytest

import problems
from problems.cube import build_model as build_cube, corner_contacts
from problems.pendulum import build_model as build_pendulum
from rs_ocp import ContactPoint, NCPDynamics, finite_difference_jacobians
from rs_ocp.dynamics.pinocchio_step import gap_law

G, DT, MASS, HALF, MU = 9.81, 1e-2, 1.0, 0.1, 0.5


def cube(all_corners=False, tol=1e-12):
    return NCPDynamics(build_cube(MASS, HALF), DT, contacts=corner_contacts(HALF, MU, bottom_only=not all_corners),
                       tol=tol, max_iter=5000, actuation=np.vstack([np.eye(3), np.zeros((3, 3))]))


def resting(dyn):
    q = pin.neutral(dyn.model)
    q[2] = HALF
    return np.concatenate([q, np.zeros(6)])


def run(dyn, x, u, steps):
    for _ in range(steps):
        x = dyn.step(x, u)
    return x


class TestCubePhysics:
    def test_at_rest_stays_at_rest_and_contacts_carry_the_weight(self):
        dyn = cube()
        x = resting(dyn)
        for _ in range(50):
            sol = dyn.solution(x, np.zeros(3))
            x = sol.x_next
            assert np.abs(x[7:]).max() < 1e-8
        assert sol.impulses[2::3].sum() == pytest.approx(MASS * G * DT, rel=1e-9)
        # the split between four redundant contacts is not unique, but it must balance the moments
        corners = np.array([c.offset for c in dyn.contacts])
        normal = sol.impulses[2::3]
        assert np.all(normal > 0)
        np.testing.assert_allclose(normal @ corners[:, :2], 0.0, atol=1e-10)
        # redundant contacts may carry internal friction, but no net horizontal impulse
        np.testing.assert_allclose(sol.impulses[0::3].sum(), 0.0, atol=1e-10)
        np.testing.assert_allclose(sol.impulses[1::3].sum(), 0.0, atol=1e-10)

    @pytest.mark.parametrize("force", [0.5 * MASS * G, 0.99 * MASS * G])
    def test_upward_force_below_weight_leaves_it_on_the_ground(self, force):
        dyn = cube()
        x = run(dyn, resting(dyn), np.array([0.0, 0.0, force]), 30)
        assert abs(x[2] - HALF) < 1e-8 and np.abs(x[7:]).max() < 1e-8

    @pytest.mark.parametrize("force", [1.2 * MASS * G, 2.0 * MASS * G])
    def test_upward_force_above_weight_lifts_with_f_over_m_minus_g(self, force):
        dyn = cube()
        k = 20
        x = run(dyn, resting(dyn), np.array([0.0, 0.0, force]), k)
        acc = force / MASS - G
        assert x[7 + 2] == pytest.approx(acc * k * DT, rel=1e-8)
        assert x[2] - HALF == pytest.approx(acc * DT**2 * k * (k + 1) / 2, rel=1e-8)

    @pytest.mark.parametrize("force", [0.3 * MU * MASS * G, 0.95 * MU * MASS * G])
    def test_push_below_friction_does_not_slide(self, force):
        dyn = cube()
        x = run(dyn, resting(dyn), np.array([force, 0.0, 0.0]), 30)
        assert abs(x[0]) < 1e-8 and np.abs(x[7:]).max() < 1e-8

    @pytest.mark.parametrize("force", [1.5 * MU * MASS * G, 3.0 * MU * MASS * G])
    def test_push_above_friction_slides_with_f_minus_mu_m_g_over_m(self, force):
        dyn = cube()
        k = 20
        x = run(dyn, resting(dyn), np.array([force, 0.0, 0.0]), k)
        acc = (force - MU * MASS * G) / MASS
        assert x[7] == pytest.approx(acc * k * DT, rel=1e-6)
        assert abs(x[2] - HALF) < 1e-8

    @pytest.mark.parametrize("backend", ["reference", "compiled"])
    def test_a_sliding_step_is_exact_with_friction_against_the_slip(self, backend):
        """Each backend's own mode checks (the Python reference's too): a cube sliding under a push past
        friction, one step solved to its exact sliding modes within a short PGS cap. A check that refused every
        sliding solution would fall back to PGS's impulses, after a polish at each restart up to the cap."""
        dyn = NCPDynamics(build_cube(MASS, HALF), DT, contacts=corner_contacts(HALF, MU, bottom_only=True),
                          max_iter=200, actuation=np.vstack([np.eye(3), np.zeros((3, 3))]), backend=backend)
        x = resting(dyn)
        x[7] = 0.2   # sliding along x
        sol = dyn.backend.solution(x, np.array([1.5 * MU * MASS * G, 0.0, 0.0]))
        assert sol.polished and not sol.fallback
        assert [m.value for modes in sol.modes for m in modes] == ["sliding"] * 4
        check_cone_and_complementarity(dyn, sol, tol=1e-9)

    def test_dropped_spinning_cube_settles_with_bounded_penetration(self):
        dyn = cube(all_corners=True, tol=1e-10)
        q = pin.integrate(dyn.model, pin.neutral(dyn.model), np.array([0, 0, 0, 0.4, -0.3, 0.2]))
        q[2] = 0.5
        x = np.concatenate([q, np.array([0.5, 0.0, 0.0, 3.0, -2.0, 5.0])])
        worst = 0.0
        for _ in range(300):
            sol = dyn.solution(x, np.zeros(3))
            x = sol.x_next
            pin.framesForwardKinematics(dyn.model, dyn.data, x[:7])
            worst = min(worst, min(dyn.data.oMf[f].translation[2] for f in dyn.contact_frames))
            check_cone_and_complementarity(dyn, sol)
        assert worst > -5e-3                            # penetration stays bounded
        assert np.abs(x[7:]).max() < 1e-6              # and the cube comes to rest

    @pytest.mark.parametrize("depth", [1e-4, 1e-2, 5e-2])
    def test_penetration_is_pushed_out_at_most_at_the_recovery_speed(self, depth):
        """A cube resting `depth` in the ground: a shallow penetration (under max_recovery_speed / 2 x dt) leaves
        in one step, a deep one at no more than max_recovery_speed: pushed out at depth / dt, 1 cm would leave
        at 1 m/s, kinetic energy from nowhere."""
        dyn = cube()
        x = resting(dyn)
        x[2] -= depth
        v_up = dyn.step(x, np.zeros(3))[7 + 2]
        if depth / DT < dyn.max_recovery_speed / 2:
            assert v_up == pytest.approx(depth / DT, rel=1e-6)
        else:
            assert 0.5 * dyn.max_recovery_speed < v_up <= dyn.max_recovery_speed + 1e-9
        # it climbs out without overshooting and comes to rest on the ground
        x = run(dyn, x, np.zeros(3), 200)
        assert abs(x[2] - HALF) < 1e-8 and np.abs(x[7:]).max() < 1e-8


def test_gap_law_meets_the_linear_law_smoothly_and_saturates():
    cap = 0.1
    y = np.linspace(-5.0, 1.0, 60001)
    b, slope = gap_law(y, cap)
    shallow = y >= -cap / 2
    np.testing.assert_array_equal(b[shallow], y[shallow])          # untouched: bit for bit
    assert np.all(b >= -cap) and np.all(np.diff(b) >= 0)            # bounded, non-decreasing
    assert b[0] == pytest.approx(-cap, rel=1e-9)
    np.testing.assert_allclose(np.gradient(b, y), slope, atol=1e-5)  # the slope is the derivative
    i = np.searchsorted(y, -cap / 2)
    assert slope[i - 1] == pytest.approx(1.0, abs=1e-3)              # C1 where the laws meet
    with pytest.raises(ValueError, match="max_recovery_speed"):
        NCPDynamics(build_pendulum(), DT, max_recovery_speed=0.0)


def test_cube_jacobians_deep_in_the_ground():
    """The saturated gap law's slope enters the Jacobian (a cube 1 cm in the ground, pushed sideways)."""
    dyn = cube()
    x = resting(dyn)
    x[2] -= 1e-2
    fd_check(dyn, x, np.array([1.0, 0.5, 2.0]))


def check_cone_and_complementarity(dyn, sol, tol=1e-7):
    """Impulses in the Coulomb cone, De Saxce complementarity lambda . (c + mu |c_T| e_N) = 0, and sliding
    friction opposite to the sliding velocity."""
    for k, contact in enumerate(dyn.contacts):
        lam, c = sol.impulses[3 * k:3 * k + 3], sol.velocities[3 * k:3 * k + 3]
        assert lam[2] >= -tol
        assert np.linalg.norm(lam[:2]) <= contact.mu * lam[2] + tol
        c_hat = c + np.array([0.0, 0.0, contact.mu * np.linalg.norm(c[:2])])
        assert c_hat[2] >= -1e-6
        assert abs(lam @ c_hat) < 1e-8
        if lam[2] > 1e-9 and np.linalg.norm(c[:2]) > 1e-6:
            assert lam[:2] @ c[:2] == pytest.approx(-np.linalg.norm(lam[:2]) * np.linalg.norm(c[:2]), rel=1e-5)


class TestJointPhysics:
    def pendulum(self, **kwargs):
        return NCPDynamics(build_pendulum(1.0, 1.0), DT, tol=1e-12, **kwargs)

    @pytest.mark.parametrize("torque", [0.2, 0.99])
    def test_pendulum_holds_still_under_torque_below_friction(self, torque):
        dyn = self.pendulum(joint_friction={"pivot": 1.0})
        x = run(dyn, np.zeros(2), np.array([torque]), 50)
        np.testing.assert_allclose(x, 0.0, atol=1e-12)

    def test_pendulum_moves_above_friction_with_net_torque(self):
        dyn = self.pendulum(joint_friction={"pivot": 1.0})
        x = dyn.step(np.zeros(2), np.array([1.5]))
        # first step from rest at the bottom: gravity torque is zero, net torque 0.5 on inertia m l^2 = 1
        assert x[1] == pytest.approx(0.5 * DT, rel=1e-6)
        assert dyn.modes(np.zeros(2), np.array([1.5])) == [("friction pivot[0]", "slipping")]

    def test_joint_limit_stops_the_joint(self):
        dyn = self.pendulum(joint_limits={"pivot": (-0.5, 0.5)})
        x = np.array([0.0, 0.0])
        for _ in range(200):
            x = dyn.step(x, np.array([20.0]))
            assert x[0] <= 0.5 + 1e-9
        assert x[0] == pytest.approx(0.5, abs=1e-9) and abs(x[1]) < 1e-8
        assert ("limit pivot upper", "active") in dyn.modes(x, np.array([20.0]))

    def test_joint_past_its_limit_returns_at_most_at_the_recovery_speed(self):
        dyn = self.pendulum(joint_limits={"pivot": (-0.5, 0.5)})
        v = dyn.step(np.array([0.6, 0.0]), np.zeros(1))[1]
        assert -dyn.max_recovery_speed <= v < -0.5 * dyn.max_recovery_speed


def fd_check(dyn, x, u, expected_modes=None, atol=1e-5, h=1e-6):
    """Analytic Jacobians against central differences with a frozen (zero) warm start and a tight solver;
    h is small enough not to cross a mode boundary at these states."""
    dyn.configure_solver(tol=1e-13, max_iter=20000, warm_start="zero")
    modes = [m for _, m in dyn.modes(x, u)]
    if expected_modes is not None:
        assert set(expected_modes) <= set(modes), modes
    x_next, fx, fu = dyn.linearize(x, u)
    fx_fd, fu_fd = finite_difference_jacobians(dyn, x, u, h=h)
    scale = max(1.0, np.abs(fx_fd).max())
    np.testing.assert_allclose(fx, fx_fd, atol=atol * scale)
    np.testing.assert_allclose(fu, fu_fd, atol=atol * max(1.0, np.abs(fu_fd).max()))
    return modes


CUBE_CASES = [
    ("sticking", np.zeros(12), np.array([1.0, 0.5, 2.0])),
    ("sliding", np.zeros(12), np.array([7.0, 1.0, 2.0])),
    ("separated", np.zeros(12), np.array([0.5, 0.0, 14.0])),
]


@pytest.mark.parametrize("name", ["cube-lift", "cube-slide"])
@pytest.mark.parametrize("mode,dx,u", CUBE_CASES)
def test_cube_jacobians_in_each_mode(name, mode, dx, u):
    dyn = problems.make(name).dynamics
    x = dyn.state.integrate(problems.make(name).x0, dx)
    fd_check(dyn, x, u, [mode])


def test_cube_jacobians_tilted_and_moving():
    """A tilted cube hitting the ground with one corner sliding while the others are separated."""
    dyn = cube(all_corners=True)
    q = pin.integrate(dyn.model, pin.neutral(dyn.model), np.array([0, 0, 0, 0.1, 0.05, 0.3]))
    q[2] = 0.115
    x = np.concatenate([q, np.array([0.2, 0.1, -0.5, 0.3, 0.2, 0.1])])
    modes = fd_check(dyn, x, np.array([0.5, 0.2, 3.0]))
    assert "sliding" in modes and "separated" in modes


@pytest.mark.parametrize("x,u,mode", [
    (np.array([0.3, 0.0]), np.array([2.7]), "stuck"),     # gravity torque 2.94 - 2.7 < friction 1
    (np.array([0.3, 0.5]), np.array([0.2]), "slipping"),
    (np.array([0.0, 0.0]), np.array([3.0]), "slipping"),
])
def test_pendulum_friction_jacobians(x, u, mode):
    fd_check(problems.make("pendulum-friction").dynamics, x, u, [mode])


@pytest.mark.parametrize("x,u,modes", [
    (np.array([0.0, 0.2, 0.0, 0.0]), np.array([0.3]), ["stuck"]),
    (np.array([0.1, 0.5, 0.4, -1.0]), np.array([5.0]), ["slipping"]),
    (np.array([0.0, 0.0, 0.0, 0.0]), np.array([4.0]), ["slipping"]),
])
def test_cartpole_friction_jacobians(x, u, modes):
    fd_check(problems.make("cartpole-friction").dynamics, x, u, modes)


@pytest.mark.parametrize("x,u,modes,h", [
    # both joints stuck: PGS leaves velocities of ~1e-10 on these coupled rows, so the differences need a
    # larger h (the torque margin to the friction level keeps the mode)
    (np.array([0.0, 0.0, 0.0, 0.0]), np.array([0.05]), ["stuck"], 1e-4),
    (np.array([0.4, -0.3, 1.0, 0.5]), np.array([2.0]), ["slipping"], 1e-6),
    (np.array([0.0, 0.0, 0.0, 0.0]), np.array([3.0]), ["slipping"], 1e-6),
])
def test_double_pendulum_friction_jacobians(x, u, modes, h):
    fd_check(problems.make("double-pendulum-friction").dynamics, x, u, modes, h=h)


@pytest.mark.parametrize("x,mode", [(np.array([0.49, 2.0]), "active"), (np.array([0.1, 0.1]), "inactive")])
def test_joint_limit_jacobians(x, mode):
    dyn = NCPDynamics(build_pendulum(), DT, joint_limits={"pivot": (-0.5, 0.5)}, joint_friction={"pivot": 0.1})
    fd_check(dyn, x, np.array([0.2]), [mode])


def test_batched_linearization_equals_per_sample():
    dyn = problems.make("cube-slide").dynamics
    dyn.configure_solver(warm_start="zero")
    x = problems.make("cube-slide").x0
    us = np.array([[1.0, 0, 2.0], [7.0, 1.0, 2.0], [0.5, 0.0, 14.0]])
    xs, fxs, fus = dyn.linearize_batch(x, us)
    for i, u in enumerate(us):
        x1, fx, fu = dyn.linearize(x, u)
        np.testing.assert_allclose(xs[i], x1, atol=1e-12)
        np.testing.assert_allclose(fxs[i], fx, atol=1e-9)
        np.testing.assert_allclose(fus[i], fu, atol=1e-9)


def test_zero_controls_give_zero_control_jacobian_on_every_problem():
    """The reason classical DDP is stuck: at rest under zero controls, df/du = 0 (sticking / stuck)."""
    for name in ("pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift", "cube-slide"):
        p = problems.make(name)
        _, _, fu = p.dynamics.linearize(p.x0, np.zeros(p.nu))
        assert np.abs(fu).max() < 1e-9, name


class TestBadInput:
    def test_contact_offset_of_wrong_shape(self):
        with pytest.raises(ValueError, match=r"contacts\[0\].offset"):
            NCPDynamics(build_cube(), DT, contacts=[ContactPoint("cube_center", (0.1, 0.1))])

    def test_negative_friction_coefficient(self):
        with pytest.raises(ValueError, match=r"contacts\[0\].mu"):
            NCPDynamics(build_cube(), DT, contacts=[ContactPoint("cube_center", (0, 0, -0.1), mu=-0.2)])

    def test_unknown_frame(self):
        with pytest.raises(ValueError, match="no frame named 'foot'"):
            NCPDynamics(build_cube(), DT, contacts=[ContactPoint("foot")])

    def test_contacts_must_be_contact_points(self):
        with pytest.raises(TypeError, match=r"contacts\[0\]"):
            NCPDynamics(build_cube(), DT, contacts=[(0.0, 0.0, -0.1)])

    def test_negative_joint_friction(self):
        with pytest.raises(ValueError, match="joint_friction"):
            NCPDynamics(build_pendulum(), DT, joint_friction={"pivot": -1.0})

    def test_unknown_joint(self):
        with pytest.raises(ValueError, match="no joint named 'elbow'"):
            NCPDynamics(build_pendulum(), DT, joint_friction={"elbow": 1.0})

    def test_bad_limits(self):
        with pytest.raises(ValueError, match="joint_limits"):
            NCPDynamics(build_pendulum(), DT, joint_limits={"pivot": (0.5, -0.5)})

    def test_unnormalised_quaternion_rejected_as_initial_state(self):
        p = problems.make("cube-lift")
        x0 = p.x0.copy()
        x0[6] = 1.5
        with pytest.raises(ValueError, match="x0"):
            type(p)(name="bad", dynamics=p.dynamics, running_cost=p.running_cost, terminal_cost=p.terminal_cost,
                    x0=x0, horizon=p.horizon, dt=p.dt, success_fn=p.success_fn, success_description="",
                    defaults=p.defaults)


@pytest.mark.parametrize("name", ["cube-slide", "solo-leg-jump"])
def test_step_is_a_function_of_state_and_control_alone(name):
    """An optimiser re-evaluates trajectories (line search, then linearisation): the same (x, u) must give the
    same x+ bit for bit whatever was computed before (a warm start from the last impulses broke that)."""
    problem = problems.make(name)
    dyn, x = problem.dynamics, problem.x0
    rng = np.random.default_rng(0)
    u = problem.u_upper * 0.3 if problem.u_upper is not None else np.array([1.0, 0.0, 2.0])
    first = dyn.step(x, u)
    for _ in range(5):   # other contact states in between: sliding, pressed, lifted
        dyn.step(x, u + rng.uniform(-1.0, 1.0, problem.nu) * 10.0)
        assert np.array_equal(dyn.step(x, u), first)
        assert np.array_equal(dyn.linearize(x, u)[0], first)


@pytest.mark.parametrize("factor,expected", [(0.999, None), (1.001, "BEYOND_FRICTION"), (1.9, "BEYOND_FRICTION")])
def test_a_stuck_joint_with_an_impulse_beyond_its_friction_level_violates_its_mode(factor, expected):
    """The mode search's check of a stuck joint: an impulse above F dt (by any margin beyond the tolerance)
    contradicts 'stuck' and is repaired to 'slipping'; one within the box does not."""
    from rs_ocp.dynamics.modes import Mode, Violation

    piece = next(p for p in problems.make("pendulum-friction").dynamics.pieces if p.kind == "friction")
    bound = float(piece.bound[0])
    (why,) = piece.violations(np.array([factor * bound]), np.array([0.0]), [Mode.STUCK], 1e-12, 1e-12)
    assert why == (None if expected is None else Violation[expected])
    if why is not None:
        assert piece.repairs[why] == (Mode.SLIPPING,)
