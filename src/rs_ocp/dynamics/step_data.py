"""The data of one NCP step, shared by the step (pinocchio_step), its mode system (mode_system) and its
derivatives (derivatives)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


class ContactCounts(NamedTuple):
    """What a dynamics' contact solves have come to so far (the counts only grow): ``steps`` solved with constraints,
    ``at_cap`` whose iterative solver (PGS) ran to its iteration cap, ``fallbacks`` where no exact mode set was
    found and the step kept the solver's approximate impulses (``StepSolution.fallback``)."""

    steps: int
    at_cap: int
    fallbacks: int


@dataclass
class Configuration:
    """Everything that depends on (q, v) only, shared by all the controls of one node (nc constraint rows)."""

    q: np.ndarray
    v: np.ndarray
    minv: np.ndarray        # (nv, nv) M^-1
    nle: np.ndarray         # (nv,) nonlinear effects
    J: np.ndarray           # (nc, nv) constraint Jacobian
    G: np.ndarray           # (nc, nc) Delassus J M^-1 J^T
    b: np.ndarray           # (nc,) gap law
    db_dgap: np.ndarray     # (nc,) its slope
    delassus: object        # the pin Delassus operator PGS solves with (degenerate rows given a diagonal)
    G_solver: np.ndarray | None = None   # (nc, nc) its matrix


@dataclass
class Selection:
    """How the mode system fixes the impulses the velocity rows leave free. V (k,): the velocity rows;
    B (k, r), N (k, k - r): orthonormal bases of the range of J_V and of its complement, the impulse
    combinations of those rows that exert no generalised force; coupled: whether a sliding contact's friction
    depends on them (then N^T lambda_V = 0, the minimum-norm choice; else PGS's own part is kept, since it
    changes no velocity); Wt and s complete the singular value decomposition of J_V."""

    V: np.ndarray
    B: np.ndarray
    N: np.ndarray
    coupled: bool
    target: np.ndarray
    Wt: np.ndarray | None = None     # (r, nv) and s (r,): J_V = B diag(s) Wt
    s: np.ndarray | None = None


@dataclass
class StepSolution:
    """One step: next state, impulses lambda (nc,), constraint velocities c (nc,), the modes of each piece,
    the solver report, and whether the impulses solve the mode equations exactly (``polished``; otherwise
    they are PGS's and ``fallback`` says why)."""

    x_next: np.ndarray
    v_next: np.ndarray
    impulses: np.ndarray
    velocities: np.ndarray
    converged: bool
    iterations: int
    modes: list = field(default_factory=list)     # one list of unit modes per piece
    polished: bool = True
    fallback: str = ""
    selection: Selection | None = None
