"""Backends: the implementations of a solve's numerical work, siblings behind one protocol (backends.base).

- "reference": numpy and Pinocchio's Python API, the readable definition and the test oracle;
- "compiled": the C++ core (rs_ocp._core) for NCPDynamics and PinocchioDynamics;
- "casadi": batched CasADi functions for symbolic problems (rs_ocp.symbolic).

This module is the one place that chooses. A dynamics object is bound to a backend when it is built
(``backend=`` of its constructor, else "auto"); ``rs_ocp.solve(..., backend=...)`` may run a problem on
another one without changing it (Problem.on_backend). "auto" takes RS_OCP_BACKEND when it is set to a
backend the dynamics offers, else the first the dynamics offers (``Dynamics.backends``) that can run it:
the compiled core falls back to the reference, with a warning once, when it is not built, and NCPDynamics
with solver="admm" runs on the reference. A backend asked for by name that cannot run the dynamics is
refused with ValueError saying why.
"""

from __future__ import annotations

import os
import warnings

from . import compiled
from .base import Backend, Bounds, DDPPasses, Estimate, Policy

BACKENDS = ("reference", "compiled", "casadi")
AUTO = "auto"

_warned = False


def _constructor(name: str):
    if name == "compiled":
        return compiled.CompiledBackend
    if name == "casadi":
        from .casadi import CasadiBackend

        return CasadiBackend
    return Backend


def choose(dynamics, requested: str | None = AUTO) -> str:
    """The name of the backend that ``dynamics`` runs on for ``requested`` (a name, "auto" or None)."""
    global _warned
    requested = AUTO if requested is None else requested
    if requested != AUTO and requested not in BACKENDS:
        raise ValueError(f"backend must be 'auto' or one of {BACKENDS}, got {requested!r}")
    offered = tuple(dynamics.backends)
    if requested != AUTO:
        if requested not in offered:
            raise ValueError(f"backend={requested!r} does not run {type(dynamics).__name__}, which offers "
                             f"{offered}")
        if requested == "compiled" and compiled.unsupported(dynamics):
            raise ValueError(f"backend='compiled': {compiled.unsupported(dynamics)}")
        return requested
    preferred = os.environ.get("RS_OCP_BACKEND", "")
    if preferred and preferred not in BACKENDS:
        raise ValueError(f"RS_OCP_BACKEND must be one of {BACKENDS}, got {preferred!r}")
    name = preferred if preferred in offered else offered[0]
    if name == "compiled" and compiled.unsupported(dynamics):
        if not compiled.available() and not _warned:
            warnings.warn(f"rs_ocp: {compiled.unsupported(dynamics)}; running on the Python reference, 15-30x "
                          f"slower", RuntimeWarning, stacklevel=4)
            _warned = True
        return "reference"
    return name


def bind(dynamics, requested: str | None = AUTO) -> Backend:
    """A backend for ``dynamics`` (see the module docstring)."""
    return _constructor(choose(dynamics, requested))(dynamics)


__all__ = ["AUTO", "BACKENDS", "Backend", "Bounds", "DDPPasses", "Estimate", "Policy", "bind", "choose"]
