"""The benchmark problems: ``make(name, **params)`` builds a rs_ocp.Problem; ``names()`` lists them."""

from __future__ import annotations

import inspect
from typing import Callable

from rs_ocp import Problem
from rs_ocp._validation import positive_int, real_number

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


# the valid ranges of the parameters that have one (weights w_* are >= 0; the others: any finite number of the
# default's type)
_POSITIVE = {"mass", "cart_mass", "pole_mass", "length", "dt", "half_side", "leg", "max_thrust", "masses",
             "lengths", "max_torque"}
_NON_NEGATIVE = {"mu", "friction", "cart_friction", "pole_friction"}


def parameters(name: str) -> dict[str, inspect.Parameter]:
    """The keyword parameters of problem ``name``'s factory (with those it forwards to, see ``extends``)."""
    factory = _entry(name)[0]
    out = {}
    while factory is not None:
        for p in inspect.signature(factory).parameters.values():
            if p.kind is not p.VAR_KEYWORD:
                out.setdefault(p.name, p)
        factory = getattr(factory, "extends", None)
    return out


def check_params(name: str, params: dict) -> dict:
    """Problem ``name``'s parameters checked by the type of their default and their range, before any model is
    built: ValueError / TypeError naming the parameter and what it accepts."""
    known = parameters(name)
    checked = {}
    for key, value in params.items():
        if key not in known:
            raise ValueError(f"{name}: unknown parameter {key!r}; known: {', '.join(sorted(known))}")
        default = known[key].default
        if key in _POSITIVE or key in _NON_NEGATIVE or key.startswith("w_"):
            bound = dict(minimum=0.0, strict=key in _POSITIVE)
        else:
            bound = {}
        where = f"{name}: parameter {key}"
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise TypeError(f"{where} must be True or False, got {value!r}")
        elif isinstance(default, int):
            value = positive_int(where, value)
        elif isinstance(default, float):
            value = real_number(where, value, **bound)
        elif isinstance(default, tuple):
            if not isinstance(value, (tuple, list)) or len(value) != len(default):
                raise TypeError(f"{where} must be a tuple of {len(default)} numbers, got {value!r}")
            value = tuple(real_number(f"{where}[{i}]", v, **bound) for i, v in enumerate(value))
        elif isinstance(default, str) and not isinstance(value, str):
            raise TypeError(f"{where} must be a string, got {value!r}")
        checked[key] = value
    return checked


def make(name: str, **params) -> Problem:
    """Build the problem ``name`` with its parameters (see each module's ``make``), checked first
    (check_params)."""
    return _entry(name)[0](**check_params(name, params))
