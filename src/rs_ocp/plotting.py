"""Figures of results (matplotlib, PNG, no display needed). Never imported by the solvers."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .result import Result, write_atomic, write_error  # noqa: E402


def label_of(result: Result) -> str:
    """A short legend label: method, smoothing, samples."""
    plain, smoothed = {"ddp": ("DDP", "RDDP"), "ipopt": ("Ipopt", "R-Ipopt")}.get(
        result.method, (result.method, f"smoothed {result.method}"))
    if result.smoothing == "none":
        return f"{plain} (no smoothing)"
    return f"{smoothed} {result.smoothing} (M={result.samples})"


def _save(fig, path):
    """Write the figure to ``path`` (if given) and return it; close it with ``close`` once done. Every figure
    is laid out by tight_layout before, so no bbox_inches="tight" (which draws the figure once more: it took
    half the time of a convergence figure's savefig)."""
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, lambda f: fig.savefig(f, dpi=120, format=path.suffix.lstrip(".") or "png"))
    return fig


def close(*figures) -> None:
    """Release figures returned by this module (a long script drawing many figures should)."""
    for fig in figures:
        plt.close(fig)


def convergence(results: Sequence[Result], labels: Sequence[str] | None = None, path: str | Path | None = None,
                x_axis: str = "iteration", title: str | None = None):
    """True cost J and ||Q_u||_inf against iterations (or wall time: x_axis="time") for several results, log
    scale, with dotted vertical lines where a result's sub-problem changed (a smaller noise, a redraw, the
    polish). Returns the Figure; writes a PNG to ``path`` if given."""
    fig, (ax_cost, ax_grad) = plt.subplots(1, 2, figsize=(11, 4))
    _draw_convergence(ax_cost, ax_grad, results, labels, x_axis)
    fig.suptitle(title or (results[0].problem if results else ""))
    fig.tight_layout()
    return _save(fig, path)


def convergence_grid(panels: Sequence[tuple[str, Sequence[Result]]], path: str | Path | None = None,
                     title: str | None = None):
    """One row per (name, results) panel: true cost and ||Q_u||_inf against iterations, as ``convergence``
    draws them. Returns the Figure; writes a PNG to ``path`` if given."""
    fig, axes = plt.subplots(len(panels), 2, figsize=(11, 3.3 * len(panels)), squeeze=False)
    for (name, results), (ax_cost, ax_grad) in zip(panels, axes):
        _draw_convergence(ax_cost, ax_grad, results, None, "iteration")
        ax_cost.set_title(name, fontsize=10, loc="left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def _draw_convergence(ax_cost, ax_grad, results, labels, x_axis):
    if x_axis not in ("iteration", "time"):
        raise ValueError(f"x_axis must be 'iteration' or 'time', got {x_axis!r}")
    labels = list(labels) if labels is not None else [label_of(r) for r in results]
    for color, result, label in zip(plt.rcParams["axes.prop_cycle"].by_key()["color"] * 4, results, labels):
        hist = result.history
        grads = np.array([r.qu_inf for r in hist])
        if len(hist) <= 1:   # a solver that stopped at once: draw its level across the plot
            ax_cost.axhline(result.cost, color=color, linestyle="--",
                            label=f"{label}: {len(hist)} iteration(s)")
            if len(hist) and grads[0] > 0:
                ax_grad.axhline(grads[0], color=color, linestyle="--", label=label)
            elif len(hist):
                ax_grad.plot([], [], color=color, linestyle="--", label=f"{label}: ||Q_u|| = 0 exactly")
            continue
        xs = np.array([getattr(r, x_axis) for r in hist])
        ax_cost.plot(xs, [r.true_cost for r in hist], color=color, label=label)
        ax_grad.plot(xs, np.where(grads > 0, grads, np.nan), color=color, label=label)
        starts = set(result.sub_problem_starts())
        for x in (x for r, x in zip(hist, xs) if r.iteration in starts):
            for ax in (ax_cost, ax_grad):
                ax.axvline(x, color=color, linestyle=":", linewidth=0.8, alpha=0.7)
    grad_name = r"$\|Q_u\|_\infty$"
    if any(r.method == "ipopt" for r in results):
        grad_name += " (Ipopt: dual infeasibility)"
    for ax, name in ((ax_cost, "true cost J"), (ax_grad, grad_name)):
        ax.set_yscale("log")
        ax.set_xlabel("iteration" if x_axis == "iteration" else "wall time [s]")
        ax.set_ylabel(name)
        ax.grid(True, which="both", alpha=0.3)
    ax_cost.legend(fontsize=8)
    if ax_grad.get_legend_handles_labels()[0]:
        ax_grad.legend(fontsize=8)


def trajectories(results: Sequence[Result], dt: float, labels: Sequence[str] | None = None,
                 path: str | Path | None = None, state_names: Sequence[str | None] | None = None,
                 control_names: Sequence[str] | None = None):
    """State and control trajectories against time for one or more results of the same problem, the axes
    labelled by state_names (nx) and control_names (nu), x[i] and u[j] when None; a state whose name is None
    (a quaternion component) is left out. A panel whose values stay within 1e-9 of their scale is drawn on a
    fixed range, not stretched over rounding noise."""
    labels = list(labels) if labels is not None else [label_of(r) for r in results]
    nx, nu = results[0].xs.shape[1], results[0].us.shape[1]
    x_names = list(state_names) if state_names is not None else [f"x[{i}]" for i in range(nx)]
    u_names = list(control_names) if control_names is not None else [f"u[{j}]" for j in range(nu)]
    shown = [i for i, name in enumerate(x_names) if name is not None]
    fig, axes = plt.subplots(len(shown) + nu, 1, figsize=(8, 1.8 * (len(shown) + nu)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for result, label in zip(results, labels):
        t = dt * np.arange(len(result.xs))
        for ax, i in zip(axes, shown):
            ax.plot(t, result.xs[:, i], label=label)
        for j in range(nu):
            axes[len(shown) + j].step(t[:-1], result.us[:, j], where="post", label=label)
    series = [np.concatenate([r.xs[:, i] for r in results]) for i in shown]
    series += [np.concatenate([r.us[:, j] for r in results]) for j in range(nu)]
    for ax, name, values in zip(axes, [x_names[i] for i in shown] + u_names, series):
        ax.set_ylabel(name, fontsize=8)
        ax.grid(True, alpha=0.3)
        finite = values[np.isfinite(values)]
        if finite.size:
            middle, scale = 0.5 * (finite.max() + finite.min()), max(1.0, float(np.abs(finite).max()))
            if finite.max() - finite.min() <= 1e-9 * scale:
                ax.set_ylim(middle - 0.05 * scale, middle + 0.05 * scale)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return _save(fig, path)


def _skeleton(model, data, q) -> list[np.ndarray]:
    """Line segments (2, 3) of a model at q: joint to parent joint, joint to each of its operational frames."""
    import pinocchio as pin

    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    segments = []
    for j in range(1, model.njoints):
        parent = model.parents[j]
        if parent > 0 or model.joints[j].nq == model.joints[j].nv:   # a floating base has no link to the world
            segments.append(np.array([data.oMi[parent].translation, data.oMi[j].translation]))
    for f, frame in enumerate(model.frames):
        if frame.type == pin.FrameType.OP_FRAME and frame.parentJoint > 0:
            segments.append(np.array([data.oMi[frame.parentJoint].translation, data.oMf[f].translation]))
    return segments


def _draw_scene(ax, model, data, x, target, ground, xlim, zlim, title):
    """One side view: the model at state x (or a note if x is not finite), the ground, the target."""
    if np.all(np.isfinite(x)):
        for seg in _skeleton(model, data, x[:model.nq]):
            ax.plot(seg[:, 0], seg[:, 2], "-", color="C0", linewidth=2)
            ax.plot(seg[:, 0], seg[:, 2], "o", color="C0", markersize=3)
    else:
        ax.text(0.5, 0.5, "state not finite", transform=ax.transAxes, ha="center", color="C3")
    if ground:
        ax.axhline(0.0, color="k", linewidth=1)
    if target is not None:
        ax.plot(target[0], target[2], "*", color="C3", markersize=12)
    ax.set_xlim(*xlim)
    ax.set_ylim(*zlim)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)


def _motion_limits(model, xs, target):
    data = model.createData()
    pts = [np.concatenate(_skeleton(model, data, x[:model.nq])) for x in xs if np.all(np.isfinite(x))]
    if target is not None:
        pts.append(np.asarray(target)[None])
    pts = np.vstack(pts) if pts else np.zeros((1, 3))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.1 * max(hi[0] - lo[0], hi[2] - lo[2], 0.2)
    return (lo[0] - pad, hi[0] + pad), (min(lo[2], 0.0) - pad, hi[2] + pad)


def filmstrip(result: Result, model, path: str | Path | None = None, frames: int = 6, target=None,
              ground: bool = True, title: str | None = None, dt: float | None = None):
    """The motion of a Pinocchio-based result as ``frames`` side views (x-z plane) side by side, drawn from the
    model's kinematics (joints, links to the operational frames), the ground z = 0 and the target (a star)."""
    idx = np.linspace(0, len(result.xs) - 1, frames).round().astype(int)
    xlim, zlim = _motion_limits(model, result.xs[idx], target)
    fig, axes = plt.subplots(1, frames, figsize=(2.4 * frames, 2.8), sharey=True, squeeze=False)
    data = model.createData()
    for ax, k in zip(axes[0], idx):
        _draw_scene(ax, model, data, result.xs[k], target, ground, xlim, zlim,
                    f"t = {k * dt:.2f} s" if dt else f"node {k}")
        ax.set_xlabel("x [m]")
        ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(2))   # a tall motion makes narrow panels
        ax.tick_params(axis="x", labelsize=7)
    axes[0][0].set_ylabel("z [m]")
    fig.suptitle(title or f"{result.problem}: {label_of(result)}")
    fig.tight_layout()
    return _save(fig, path)


def animation(result: Result, model, path: str | Path, target=None, fps: int = 20, ground: bool = True,
              max_frames: int = 80) -> Path:
    """An animated GIF of the motion (side view), written with Pillow through matplotlib."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    idx = np.unique(np.linspace(0, len(result.xs) - 1, min(max_frames, len(result.xs))).round().astype(int))
    xlim, zlim = _motion_limits(model, result.xs[idx], target)
    fig, ax = plt.subplots(figsize=(4, 4))
    data = model.createData()

    def draw(i):
        ax.clear()
        _draw_scene(ax, model, data, result.xs[idx[i]], target, ground, xlim, zlim,
                    f"{result.problem}: node {idx[i]}")

    anim = FuncAnimation(fig, draw, frames=len(idx))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.tmp{path.suffix}")   # renamed into place once complete
    try:
        anim.save(partial, writer=PillowWriter(fps=fps))
        os.replace(partial, path)
    except OSError as exc:
        raise write_error(path, exc) from None
    finally:
        partial.unlink(missing_ok=True)
        plt.close(fig)
    return path
