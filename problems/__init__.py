"""The benchmark problems: ``make(name, **params)`` builds a rs_ocp.Problem; ``names()`` lists them."""

from __future__ import annotations

import sys
from typing import Callable

from rs_ocp import Problem

from . import cartpole, cube, double_pendulum, pendulum, quadrotor

_REGISTRY: dict[str, Callable[..., Problem]] = {
    "pendulum": pendulum.make,
    "pendulum-friction": pendulum.make_friction,
    "cartpole-friction": cartpole.make,
    "double-pendulum-friction": double_pendulum.make,
    "cube-lift": cube.make_lift,
    "cube-slide": cube.make_slide,
    "quadrotor-takeoff": quadrotor.make,
}


def names() -> list[str]:
    """The registered problem names."""
    return sorted(_REGISTRY)


def describe(name: str) -> str:
    """The first line of a problem's documentation."""
    doc = sys.modules[_factory(name).__module__].__doc__ or name
    return doc.strip().splitlines()[0]


def _factory(name: str) -> Callable[..., Problem]:
    if name not in _REGISTRY:
        raise ValueError(f"problem: unknown problem name {name!r}; known: {', '.join(names())}")
    return _REGISTRY[name]


def make(name: str, **params) -> Problem:
    """Build the problem ``name`` with its parameters (see each module's ``make``)."""
    return _factory(name)(**params)
