"""The benchmark problems: ``make(name, **params)`` builds a rs_ocp.Problem; ``names()`` lists them.

Besides the registered names, ``name`` may be a user's factory (a function returning a Problem, its keyword
parameters the problem's): ``path/to/file.py:function`` or ``package.module:function``; and a package can
register its own problems under the entry-point group ``rs_ocp.problems`` (name = "module:function").
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import sys
from pathlib import Path
from typing import Callable

from rs_ocp import Problem
from rs_ocp.validation import UserCodeError, positive_int, real_number

from . import cartpole, cube, double_pendulum, pendulum, quadrotor, solo_leg

_REGISTRY: dict[str, tuple[Callable[..., Problem], str]] = {
    "pendulum": (pendulum.make, "pendulum swing-up, smooth dynamics (the paper's set-up, N = 400)"),
    "pendulum-friction": (pendulum.make_friction, "pendulum swing-up with joint dry friction"),
    "cartpole-friction": (cartpole.make, "cart-pole swing-up, dry friction on both joints, force on the cart"),
    "double-pendulum-friction": (double_pendulum.make, "double pendulum swing-up, one actuated joint, friction"),
    "cube-lift": (cube.make_lift, "lift a cube resting on the ground (corner contacts, Coulomb friction)"),
    "cube-slide": (cube.make_slide, "slide a cube along the ground (corner contacts, Coulomb friction)"),
    "quadrotor-takeoff": (quadrotor.make, "quadrotor take-off from the ground to 1 m (landing contacts)"),
    "solo-leg-jump": (solo_leg.make, "the ODRI leg test stand (one Solo leg on a vertical guide, 0.65 kg) jumps "
                                     "30 cm (foot contact; needs example-robot-data)"),
    "solo-leg-jump-heavy": (solo_leg.make_heavy, "the whole 2.5 kg Solo on one leg jumps 30 cm, torques up to "
                                                 "8 N m (needs example-robot-data)"),
}


# The lowest true cost known for each shipped problem at its default parameters, and where it comes from (the
# problem pages, docs/problems/): what the studies measure gaps against.
BEST_KNOWN: dict[str, tuple[float, str]] = {
    "pendulum": (0.183827, "classical Ipopt from RDDP seed 17"),
    "pendulum-friction": (0.127999, "classical DDP from RDDP seed 19"),
    "cartpole-friction": (0.717945, "classical DDP from start 2 of the 4-start RDDP solve of seed 13"),
    "double-pendulum-friction": (0.317374, "classical DDP from R-Ipopt seed 2"),
    "cube-lift": (0.0054952, "the closed-form best straight lift, problems.cube.vertical_optimum"),
    "cube-slide": (0.153743, "classical DDP from RDDP seed 11"),
    "quadrotor-takeoff": (0.312023, "the closed form problems.quadrotor.vertical_optimum"),
    "solo-leg-jump": (0.968734, "start 1 of the 4-start RDDP solve of seed 18 at the defaults (both searches), then "
                                 "classical DDP (2026-12-25)"),
    "solo-leg-jump-heavy": (2.90091, "start 2 of the 4-start RDDP solve of seed 17 at the defaults (both searches), "
                                     "then the stop-release polish and classical DDP (2026-12-25)"),
}

ENTRY_POINTS = "rs_ocp.problems"


def names() -> list[str]:
    """The registered problem names (with those of the entry-point group rs_ocp.problems)."""
    return sorted(set(_REGISTRY) | {ep.name for ep in importlib.metadata.entry_points(group=ENTRY_POINTS)})


def describe(name: str) -> str:
    """A one-line description of a problem."""
    return _entry(name)[1]


def _entry(name: str) -> tuple[Callable[..., Problem], str]:
    if name in _REGISTRY:
        return _REGISTRY[name]
    for ep in importlib.metadata.entry_points(group=ENTRY_POINTS):
        if ep.name == name:
            return _described(ep.load(), name)
    if ":" in name:
        return _described(_user_factory(name), name)
    raise ValueError(f"problem: unknown problem name {name!r}; known: {', '.join(names())} (or a factory: "
                     f"path/to/file.py:function or package.module:function)")


def _described(factory, name: str) -> tuple[Callable[..., Problem], str]:
    if not callable(factory):
        raise ValueError(f"problem: {name!r} is not a function (a factory that returns a Problem)")
    doc = inspect.getdoc(factory) or ""
    return _checked(factory, name), doc.splitlines()[0] if doc else f"the problem of {name}"


def _checked(factory, name: str) -> Callable[..., Problem]:
    """The factory, checking that what it returns is a Problem; an exception it raises is re-raised as a
    UserCodeError naming it."""
    def make(**params):
        try:
            problem = factory(**params)
        except Exception as exc:   # the user's code: say which function raised what
            raise UserCodeError(f"problem: {name} raised {type(exc).__name__}: {exc}") from exc
        if not isinstance(problem, Problem):
            raise TypeError(f"problem: {name} returned a {type(problem).__name__}, not a rs_ocp.Problem")
        return problem

    make.__signature__ = inspect.signature(factory)
    return make


def _user_factory(spec: str):
    """The function of ``file.py:function`` (a path, relative to the working directory) or
    ``package.module:function``; ValueError naming what is missing."""
    where, _, function = spec.rpartition(":")
    if not where or not function:
        raise ValueError(f"problem: {spec!r} must be path/to/file.py:function or package.module:function")
    if where.endswith(".py"):
        path = Path(where).resolve()
        if not path.is_file():
            raise ValueError(f"problem: no file {where!r} (from {spec!r})")
        module_name = f"rs_ocp_user_{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
        module = sys.modules.get(module_name)
        if module is None:
            loader = importlib.util.spec_from_file_location(module_name, path)
            module = importlib.util.module_from_spec(loader)
            sys.modules[module_name] = module
            try:
                loader.loader.exec_module(module)
            except Exception as exc:
                del sys.modules[module_name]
                raise ValueError(f"problem: {where} failed to load ({type(exc).__name__}: {exc})") from exc
    else:
        try:
            module = importlib.import_module(where)
        except ImportError as exc:
            raise ValueError(f"problem: cannot import module {where!r} (from {spec!r}: {exc})") from None
    if not hasattr(module, function):
        functions = sorted(n for n, v in vars(module).items() if inspect.isfunction(v) and not n.startswith("_"))
        raise ValueError(f"problem: {where} has no function {function!r}; its functions: {', '.join(functions)}")
    return getattr(module, function)


# the valid ranges of the parameters that have one (weights w_* are >= 0; the others: any finite number of the
# default's type)
_POSITIVE = {"mass", "cart_mass", "pole_mass", "length", "dt", "half_side", "leg", "max_thrust", "masses",
             "lengths", "max_torque", "height", "lift", "hip_range",   # a target above the start, ranges
             "max_velocity"}
_NON_NEGATIVE = {"mu", "friction", "cart_friction", "pole_friction", "hold_torque"}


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
    params = check_params(name, params)
    problem = _entry(name)[0](**params)
    name, params = normalized(name, params)
    problem.origin = ("problems:make", tuple(sorted((("name", name),) + params)))
    return problem


def normalized(name: str, params: dict) -> tuple:
    """(name, parameters) as runs and Problem.origin record them: a factory file.py:function by its absolute path (a
    worker may run in another directory), the parameters as sorted (name, value) pairs, lists as tuples."""
    where, sep, function = name.rpartition(":")
    if sep and where.endswith(".py"):
        name = f"{Path(where).resolve()}:{function}"
    return name, tuple(sorted((k, _frozen(v)) for k, v in params.items()))


def _frozen(value):
    return tuple(_frozen(v) for v in value) if isinstance(value, (list, tuple)) else value
