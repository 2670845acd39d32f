"""The benchmark problems: ``make(name, **params)`` builds a rs_ocp.Problem; ``names()`` lists them."""

from __future__ import annotations

from typing import Callable

from rs_ocp import Problem

from . import cartpole, cube, double_pendulum, pendulum, quadrotor, solo_leg

_REGISTRY: dict[str, tuple[Callable[..., Problem], str]] = {
    "pendulum": (pendulum.make, "pendulum swing-up, smooth dynamics (the paper's set-up, N = 400)"),
    "pendulum-friction": (pendulum.make_friction, "pendulum swing-up with joint dry friction"),
    "cartpole-friction": (cartpole.make, "cart-pole swing-up, dry friction on both joints, force on the cart"),
    "double-pendulum-friction": (double_pendulum.make, "double pendulum swing-up, one actuated joint, friction"),
    "cube-lift": (cube.make_lift, "lift a cube resting on the ground (corner contacts, Coulomb friction)"),
    "cube-slide": (cube.make_slide, "slide a cube along the ground (corner contacts, Coulomb friction)"),
    "quadrotor-takeoff": (quadrotor.make, "quadrotor take-off from the ground to 1 m (landing contacts)"),
    "solo-leg-jump": (solo_leg.make, "one Solo leg (hip, knee, vertical base) jumps 30 cm (foot contact; "
                                     "needs example-robot-data)"),
}


def names() -> list[str]:
    """The registered problem names."""
    return sorted(_REGISTRY)


def describe(name: str) -> str:
    """A one-line description of a problem."""
    return _entry(name)[1]


def _entry(name: str) -> tuple[Callable[..., Problem], str]:
    if name not in _REGISTRY:
        raise ValueError(f"problem: unknown problem name {name!r}; known: {', '.join(names())}")
    return _REGISTRY[name]


def make(name: str, **params) -> Problem:
    """Build the problem ``name`` with its parameters (see each module's ``make``)."""
    return _entry(name)[0](**params)
