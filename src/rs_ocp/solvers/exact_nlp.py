"""The smoothed multiple-shooting NLP of a symbolic problem as one CasADi graph (``IpoptOptions(hessian="exact")``).

For a problem from rs_ocp.symbolic (SymbolicDynamics, SymbolicCost, constraints from symbolic_constraint) and
the first-order estimator, sub-problem k's NLP (the layout of ShootingEvaluator, x_t = xbar_t + dx_t) is

    min_w  sum_t l(x_t, u_t, t) + l_N(x_N)   s.t.   (1/M) sum_i f(x_t, u_t + eps z_ti) - x_{t+1} = 0,  g <= 0,  h = 0

written as CasADi expressions, the step mapped over the N x M samples. The frozen samples z (N, M, nu), eps and
xbar are the NLP's parameters, so the graph is built once per sample count M and a new draw, a new noise level
or a new warm start does not rebuild it; Ipopt gets the exact Hessian of the Lagrangian and the exact
sparsity from CasADi. The gradient of the frozen-sample mean is the first-order estimator, so both paths
solve the same NLP; the callback path (rs_ocp.solvers.multiple_shooting) gives Ipopt a Gauss-Newton or
quasi-Newton Hessian instead.

With ``IpoptOptions(codegen=True)`` the NLP's functions (f, g, the gradient, the constraint Jacobian and the
Hessian of the Lagrangian) are written as C by CasADi's code generation, compiled once with the system's C
compiler (``cc -O1``) into a shared library cached under ``$RS_OCP_CACHE`` (default ``~/.cache/rs_ocp``),
``codegen/<hash of the source>.so``, and Ipopt runs on that library instead of CasADi's virtual machine.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from ..problem import Problem
from ..smoothing import SmoothedDynamics


def exact_unsupported(problem: Problem, estimator: str) -> str:
    """Why the exact NLP cannot be built for ``problem`` ("" when it can)."""
    from ..symbolic import SymbolicCost, SymbolicDynamics

    if not isinstance(problem.dynamics, SymbolicDynamics):
        return (f"the dynamics are {type(problem.dynamics).__name__}, not SymbolicDynamics (a problem from "
                f"rs_ocp.symbolic)")
    for label, cost in (("running", problem.running_cost), ("terminal", problem.terminal_cost)):
        if not isinstance(cost, SymbolicCost):
            return f"the {label} cost is {type(cost).__name__}, not a SymbolicCost"
    for k, c in enumerate(problem.constraints):
        if getattr(c, "casadi_function", None) is None:
            return f"constraints[{k}] ({c.name}) is not a symbolic_constraint"
    if estimator != "first-order":
        return f"estimator={estimator!r}: the exact NLP differentiates the frozen-sample mean (first order)"
    return ""


class ExactGraph:
    """The NLP of one sample count M in w (n,) and the parameters p = (z (N*M*nu), eps, xbar ((N+1)*nx)):
    ``nlp`` is the Function (x, p) -> (f, g) that casadi.nlpsol takes, ``constraints`` (w, p) -> g."""

    def __init__(self, problem: Problem, samples: int, constraint_rows):
        dyn, N, M = problem.dynamics, problem.horizon, samples
        nx, nu = dyn.nx, dyn.nu
        w = ca.MX.sym("w", N * (nu + nx))
        z, eps, xbar = ca.MX.sym("z", N * M * nu), ca.MX.sym("eps"), ca.MX.sym("xbar", (N + 1) * nx)
        blocks = ca.reshape(w, nu + nx, N)            # column t: (u_t, dx_{t+1})
        U = blocks[:nu, :]
        X = ca.horzcat(ca.DM(problem.x0), ca.reshape(xbar, nx, N + 1)[:, 1:] + blocks[nu:, :])
        node = np.repeat(np.arange(N), M)             # sample (t, i) is column t M + i
        x_next = dyn.step_function.map(N * M)(X[:, list(node)], U[:, list(node)] + eps * ca.reshape(z, nu, N * M))
        average = ca.DM(np.kron(np.eye(N), np.full((M, 1), 1.0 / M)))   # (N M, N): the mean over a node's samples
        defects = ca.mtimes(x_next, average) - X[:, 1:]
        running = problem.running_cost.value_function.map(N)(X[:, :N], U, ca.DM(np.arange(N, dtype=float)).T)
        terminal = problem.terminal_cost.value_function(X[:, N], ca.DM.zeros(0, 1), 0.0)
        rows = []
        for _, c, t, _ in constraint_rows:
            rows.append(c.casadi_function(X[:, t], U[:, t]) if c.uses_control and t < N else
                        c.casadi_function(X[:, t]))
        p = ca.vertcat(z, eps, xbar)
        g = ca.vertcat(ca.vec(defects), *rows)
        # one SX function, expanded from the mapped MX graph: evaluated without CasADi's MX virtual machine,
        # and nlpsol built on the same Function object reuses its derivative functions (built once)
        # (named "nlp": a compiled library's functions are found by the prefix nlp_)
        self.nlp = ca.Function("nlp", [w, p], [ca.sum2(running) + terminal, g], ["x", "p"], ["f", "g"]).expand()
        self.constraints = ca.Function("constraints", [w, p], [g]).expand()
        self.samples = M
        self._library: str | None = None

    def library(self) -> str:
        """The path of the compiled library of this NLP (built on first use, then taken from the cache)."""
        if self._library is None:
            self._library = compile_nlp(self.nlp)
        return self._library


def cache_folder() -> Path:
    return Path(os.environ.get("RS_OCP_CACHE") or Path.home() / ".cache" / "rs_ocp") / "codegen"


def compile_nlp(nlp: ca.Function) -> str:
    """nlpsol's functions of ``nlp`` (CasADi's generate_dependencies) compiled into a shared library, kept in
    cache_folder() under the hash of their C source; its path. RuntimeError naming the compiler's complaint."""
    compiler = shutil.which(os.environ.get("CC", "cc"))
    if compiler is None:
        raise RuntimeError("codegen=True needs a C compiler (cc, or $CC) on the PATH; install one (e.g. gcc) or "
                           "give codegen=False")
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        os.chdir(tmp)   # generate_dependencies writes into the working folder
        try:
            ca.nlpsol("codegen", "ipopt", nlp, {"print_time": False}).generate_dependencies("nlp.c",
                                                                                           {"with_header": False})
        finally:
            os.chdir(cwd)
        source = Path(tmp) / "nlp.c"
        folder = cache_folder()
        library = folder / f"{hashlib.sha256(source.read_bytes()).hexdigest()[:20]}.so"
        if library.exists():
            return str(library)
        folder.mkdir(parents=True, exist_ok=True)
        fd, partial = tempfile.mkstemp(dir=folder, prefix=f".{library.stem}.", suffix=".so")   # this process's own
        os.close(fd)
        try:
            run = subprocess.run([compiler, "-shared", "-fPIC", "-O1", str(source), "-o", partial, "-lm"],
                                 capture_output=True, text=True)
            if run.returncode != 0:
                raise RuntimeError(f"codegen: {compiler} failed on CasADi's C source: "
                                   f"{(run.stderr.strip().splitlines() or ['?'])[-1]}")
            os.replace(partial, library)   # complete, or not there (two processes compiling it: the last wins)
        finally:
            if os.path.exists(partial):
                os.unlink(partial)
    return str(library)


def parameters(model: SmoothedDynamics, xbar: np.ndarray, horizon: int) -> np.ndarray:
    """The graph's parameter vector p for a sub-problem: its frozen samples, its noise, its xbar."""
    z, eps = model.node_samples(slice(0, horizon))
    return np.concatenate([np.asarray(z, float).ravel(), [eps], np.asarray(xbar, float).ravel()])
