"""The compiled core (rs_ocp._core, C++ against Pinocchio, built by ``pip install .``) and the choice between it
and the Python reference.

The reference (rs_ocp.dynamics.pinocchio_step, constraints, mode_system, derivatives, and
rs_ocp.smoothing) is the readable definition; the compiled step follows it line for line (src/core/) and is
tested against it. ``backend()`` says which one new dynamics use: "compiled" when the module is importable,
unless the environment variable RS_OCP_BACKEND=reference asks for the reference; a dynamics object takes
``backend=`` to choose for itself. Without the module the package says so once and runs on the reference.
"""

from __future__ import annotations

import os
import warnings

BACKENDS = ("compiled", "reference")

try:
    from .. import _core
except ImportError as exc:   # a source checkout without a build, or a failed build
    _core = None
    _IMPORT_ERROR = str(exc)
else:
    _IMPORT_ERROR = ""

_warned = False


def available() -> bool:
    """Whether the compiled core could be imported."""
    return _core is not None


def backend(requested: str | None = None) -> str:
    """The backend new dynamics use: ``requested`` if given, else RS_OCP_BACKEND, else "compiled" when it is
    available. Asking for "compiled" without the module falls back to the reference with a warning (once)."""
    global _warned
    choice = requested if requested is not None else os.environ.get("RS_OCP_BACKEND", "compiled")
    if choice not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {choice!r}")
    if choice == "compiled" and _core is None:
        if not _warned:
            warnings.warn(f"rs_ocp's compiled core is not available ({_IMPORT_ERROR}); running on the Python "
                          f"reference, 5-50x slower. Reinstall with `pip install .` to build it.", RuntimeWarning,
                          stacklevel=3)
            _warned = True
        return "reference"
    return choice


def make_step(dynamics):
    """The compiled twin of an NCPDynamics (or, without constraints, of smooth semi-implicit Euler dynamics):
    the same model, actuation, constraint pieces and solver settings."""
    core = _core.Step(dynamics.model.saveToString(), dynamics.B, dynamics.dt, getattr(dynamics, "baumgarte", 1.0),
                      getattr(dynamics, "max_recovery_speed", 0.1), getattr(dynamics, "tol", 1e-10),
                      int(getattr(dynamics, "max_iter", 2000)), getattr(dynamics, "warm_start", "zero") == "previous")
    for piece in getattr(dynamics, "pieces", []):
        piece.add_to_compiled(core, dynamics.model)
    if core.nc != getattr(dynamics, "nc", 0):
        raise RuntimeError(f"compiled step has {core.nc} constraint rows, the reference {dynamics.nc}")
    return core


def cost_model(terms: list[tuple], model_text: str, nx: int, nu: int):
    """A compiled cost (rs_ocp._core.CostModel) from Cost.compiled_terms() on the state model ``model_text``
    ("" for a vector state of size nx)."""
    cost = _core.CostModel(model_text, nx, nu)
    for term in terms:
        if term[0] == "control":
            cost.add_control(term[1], term[2])
        elif term[0] == "state":
            cost.add_state(term[1], term[2])
        else:
            cost.add_frame(term[1], term[2], term[3], term[4])
    return cost
