"""Argument checks shared by the public entry points: each error names the argument it is about."""

from __future__ import annotations

import contextlib
import importlib.util
import inspect
import numbers
import sysconfig
from pathlib import Path

import numpy as np


class UserCodeError(ValueError):
    """An exception raised by a user's code (a problem factory, a success criterion), re-raised with the name
    of the function and of its file, and what it raised: "plain.py:make raised ZeroDivisionError: ..."."""


def code_name(function) -> str:
    """``file.py:qualname`` of a function (its qualname alone where the file is unknown)."""
    try:
        where = Path(inspect.getsourcefile(function) or "").name
    except TypeError:
        where = ""
    name = getattr(function, "__qualname__", None) or type(function).__name__
    return f"{where}:{name}" if where else name


@contextlib.contextmanager
def naming_user_code(what: str):
    """Re-raise an exception raised in a user's code (the deepest frame of its traceback that is outside
    rs_ocp, the shipped problems, the standard library and the installed packages) as UserCodeError
    "FILE.py:function (``what``) raised Kind: message"; any other exception as it is."""
    try:
        yield
    except UserCodeError:
        raise
    except Exception as exc:
        where = _user_frame(exc.__traceback__)
        if where is None:
            raise
        raise UserCodeError(f"{where} ({what}) raised {type(exc).__name__}: {exc}") from exc


def _user_frame(tb) -> str | None:
    ours = [Path(__file__).resolve().parent]
    spec = importlib.util.find_spec("problems")
    if spec is not None and spec.origin:
        ours.append(Path(spec.origin).resolve().parent)
    ours += [Path(sysconfig.get_paths()[key]).resolve() for key in ("stdlib", "platstdlib", "purelib", "platlib")]
    codes = []
    while tb is not None:
        codes.append(tb.tb_frame.f_code)
        tb = tb.tb_next
    for code in reversed(codes):
        path = Path(code.co_filename)
        if code.co_filename.startswith("<") or not path.is_file():
            continue
        if not any(path.resolve().is_relative_to(root) for root in ours):
            return f"{path.name}:{getattr(code, 'co_qualname', code.co_name)}"
    return None


def as_finite_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """Return ``value`` as a float array of exactly ``shape``, or raise naming ``name``.

    Raises TypeError when the value is not numeric, ValueError on a wrong shape or a NaN / inf entry.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array of shape {shape}, got {type(value).__name__}") from exc
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf entries")
    return arr


def positive_int(name: str, value, minimum: int = 1) -> int:
    """Return ``value`` as an int >= ``minimum``, or raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def flag(name: str, value) -> bool:
    """Return ``value`` as a bool (True or False, numpy's included), or raise naming ``name``."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def real_number(name: str, value, *, minimum: float | None = None, strict: bool = False) -> float:
    """Return ``value`` as a finite float (>= or > ``minimum``), or raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if minimum is not None:
        if strict and value <= minimum:
            raise ValueError(f"{name} must be > {minimum}, got {value}")
        if not strict and value < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value
