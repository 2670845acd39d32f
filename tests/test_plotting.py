"""Figures: convergence plots and pictures of the motion drawn from the model's kinematics."""

import numpy as np
import pytest

import problems
from rs_ocp import Result, plotting


def fake_result(problem, xs):
    n = len(xs) - 1
    return Result(problem=problem.name, method="ddp", smoothing="none", samples=0, seed=0, status="converged",
                  success=False, message="", cost=0.0, xs=np.asarray(xs), us=np.zeros((n, problem.nu)),
                  iterations=0, dynamics_evals=0, jacobian_evals=0, wall_time=0.0)


def test_skeleton_follows_the_kinematics():
    p = problems.make("pendulum", length=0.7)
    model = p.dynamics.model
    up = plotting._skeleton(model, model.createData(), np.array([np.pi]))
    tip = max(up, key=lambda seg: np.abs(seg[1]).sum())[1]
    np.testing.assert_allclose(tip, [0.0, 0.0, 0.7], atol=1e-12)


def test_filmstrip_and_gif_are_written(tmp_path):
    p = problems.make("double-pendulum-friction", horizon=20)
    xs = np.zeros((21, 4))
    xs[:, 0] = np.linspace(0, np.pi, 21)
    res = fake_result(p, xs)
    fig = plotting.filmstrip(res, p.dynamics.model, path=tmp_path / "film.png", frames=5, target=p.target, dt=p.dt)
    assert len(fig.axes) == 5
    assert (tmp_path / "film.png").stat().st_size > 5000
    gif = plotting.animation(res, p.dynamics.model, tmp_path / "motion.gif", target=p.target)
    head = gif.read_bytes()[:6]
    assert head in (b"GIF87a", b"GIF89a")


def test_convergence_rejects_unknown_axis():
    with pytest.raises(ValueError, match="x_axis"):
        plotting.convergence([], x_axis="evals")


def test_filmstrip_of_a_diverged_result_marks_the_lost_frames(tmp_path):
    p = problems.make("double-pendulum-friction", horizon=20)
    xs = np.zeros((21, 4))
    xs[12:] = np.nan                                  # a solve that diverged keeps its non-finite rollout
    fig = plotting.filmstrip(fake_result(p, xs), p.dynamics.model, path=tmp_path / "film.png", frames=3)
    notes = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert notes == ["state not finite"]              # frames at nodes 0, 10, 20: the last one is lost
    assert (tmp_path / "film.png").stat().st_size > 3000
    plotting.close(fig)
