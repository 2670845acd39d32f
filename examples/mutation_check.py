"""A mutation check of the test suite: small, plausible bugs planted one at a time in a copy of the source, the
tests that should catch each run against it, and the outcome tabulated (caught, by which test; or missed).

    python examples/mutation_check.py [--only NAME] [--out rs_ocp_out/mutation.json]

The mutants of the Python source (the step, the smoothing estimators, the DDP passes and line search, the
schedule, the continuation, the costs, the result files) run with the installed compiled core
(rs_ocp/_core*.so copied in), so a mutant of the reference is caught by the tests that hold the compiled
backend to it. The mutants of the C++ core (CPP_MUTANTS, ``--cpp``) are built each into their copy (``pip
wheel``, a few minutes a mutant) and run with it in place of the installed core.

    python examples/mutation_check.py --cpp [--only NAME]

``--tree DIR`` runs the same mutants on another checkout of the project (its src/ and tests/; its compiled
core built once from it), e.g. the commit before a change to the tests, so that the two tables say which
mutants the change taught the suite to catch. A mutant whose text that tree's code does not have is "n/a"
there; one whose test files it does not have runs against its whole suite. ``--table BEFORE.json AFTER.json``
prints the two side by side.

    git worktree add /tmp/before 2ae94db
    python examples/mutation_check.py --tree /tmp/before --out rs_ocp_out/mutation-before.json [--cpp]
    python examples/mutation_check.py --table rs_ocp_out/mutation-before.json rs_ocp_out/mutation.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str          # relative to src/
    before: str        # the exact text replaced (must occur once)
    after: str
    tests: tuple[str, ...]


MUTANTS = [
    Mutant("sliding contact friction opposes the slip: sign flipped", "rs_ocp/dynamics/constraints.py",
           "if mode == Mode.SLIDING and not (np.hypot(c[0], c[1]) > vel_tol and lam[:2] @ c[:2] < 0.0):",
           "if mode == Mode.SLIDING and not (np.hypot(c[0], c[1]) > vel_tol and lam[:2] @ c[:2] > 0.0):",
           ("tests/test_ncp_step.py", "tests/test_backend_conformance.py", "tests/test_jacobian_properties.py")),
    Mutant("joint friction's slipping impulse: sign flipped", "rs_ocp/dynamics/constraints.py",
           "return self._row_types(modes, Mode.STUCK, self.bound * np.sign(lam))",
           "return self._row_types(modes, Mode.STUCK, -self.bound * np.sign(lam))",
           ("tests/test_jacobian_properties.py", "tests/test_backend_conformance.py")),
    Mutant("stuck friction bound check loosened", "rs_ocp/dynamics/constraints.py",
           "if mode == Mode.STUCK and abs(lam_r) > bound + lam_tol:",
           "if mode == Mode.STUCK and abs(lam_r) > 2 * bound + lam_tol:",
           ("tests/test_ncp_step.py", "tests/test_backend_conformance.py", "tests/test_jacobian_properties.py")),
    Mutant("reference estimator averages over M + 1 samples", "rs_ocp/backends/base.py",
           "return Estimate(x_next, fxs.mean(axis=0), fus.mean(axis=0), x_stderr,",
           "return Estimate(x_next, fxs.mean(axis=0), fus.sum(axis=0) / (len(fus) + 1), x_stderr,",
           ("tests/test_backend_conformance.py", "tests/test_smoothing.py")),
    Mutant("reference estimator's standard error with ddof 0", "rs_ocp/backends/base.py",
           "return values.std(axis=0, ddof=1) / np.sqrt(m)", "return values.std(axis=0, ddof=0) / np.sqrt(m)",
           ("tests/test_backend_conformance.py", "tests/test_smoothing.py")),
    Mutant("zero-order estimator without the 1/eps", "rs_ocp/backends/base.py",
           "fus = diffs[:, :, None] * z[:, None, :] / eps", "fus = diffs[:, :, None] * z[:, None, :]",
           ("tests/test_backend_conformance.py", "tests/test_smoothing.py")),
    Mutant("Armijo test: sign of the predicted decrease flipped", "rs_ocp/solvers/ddp.py",
           "predicted = -(a * policy.dv1 + a * a * policy.dv2)", "predicted = (a * policy.dv1 + a * a * policy.dv2)",
           ("tests/test_ddp.py",)),
    Mutant("line search accepts without the Armijo test", "rs_ocp/solvers/ddp.py",
           "if np.isfinite(cost_new) and lin.cost - cost_new >= opt.armijo * predicted:",
           "if np.isfinite(cost_new):", ("tests/test_ddp.py",)),
    Mutant("line search ignores the true-cost growth limit", "rs_ocp/solvers/ddp.py",
           "if np.isfinite(true_new[0]) and true_new[0] <= limit:", "if np.isfinite(true_new[0]):",
           ("tests/test_never_worse.py",)),
    Mutant("backward pass: value Hessian not symmetrised, feedback term dropped", "rs_ocp/backends/base.py",
           "vxx = qxx + K[t].T @ (quu @ K[t] + qux) + qux.T @ K[t]", "vxx = qxx + qux.T @ K[t]",
           ("tests/test_backend_conformance.py", "tests/test_ddp.py")),
    Mutant("backward pass: predicted decrease without its quadratic term", "rs_ocp/backends/base.py",
           "dv2 += 0.5 * k[t] @ quu_k", "dv2 += 0.0 * k[t] @ quu_k",
           ("tests/test_backend_conformance.py", "tests/test_ddp.py")),
    Mutant("backward pass: ||Q_u|| over the clamped controls too", "rs_ocp/backends/base.py",
           "qu_inf = max(qu_inf, float(np.max(np.abs(qu[free]))))", "qu_inf = max(qu_inf, float(np.max(np.abs(qu))))",
           ("tests/test_backend_conformance.py", "tests/test_box_qp.py", "tests/test_ddp.py")),
    Mutant("reference line search does not clip to the bounds", "rs_ocp/backends/base.py",
           "us_new[t] = np.clip(us_new[t], lower, upper)", "us_new[t] = us_new[t]",
           ("tests/test_backend_conformance.py", "tests/test_box_qp.py")),
    Mutant("regularisation not lowered after a step", "rs_ocp/solvers/ddp.py",
           "reg = max(reg / opt.reg_factor, opt.reg_min)", "reg = reg",
           ("tests/test_never_worse.py", "tests/test_ddp.py")),
    Mutant("adaptive schedule stops on eps alone", "rs_ocp/schedule.py",
           "if eps < self.eps_min and alpha < self.alpha_min:", "if eps < self.eps_min:",
           ("tests/test_schedule.py",)),
    Mutant("adaptive schedule divides alpha by rho", "rs_ocp/schedule.py",
           "eps, alpha = eps / self.rho, alpha / self.gamma", "eps, alpha = eps / self.rho, alpha / self.rho",
           ("tests/test_schedule.py",)),
    Mutant("redraw when the sub-problem improved", "rs_ocp/schedule.py",
           "return redraws_done < self.redraws and not end_cost < (1.0 - self.redraw_tol) * start_cost",
           "return redraws_done < self.redraws and end_cost < (1.0 - self.redraw_tol) * start_cost",
           ("tests/test_schedule.py",)),
    Mutant("a result worse than the start returned as it is", "rs_ocp/solvers/_continuation.py",
           "worse = not np.isfinite(cost) or (np.isfinite(self.start_cost) and rank(cost, violation) > start_rank)",
           "worse = not np.isfinite(cost)", ("tests/test_never_worse.py",)),
    Mutant("control cost gradient without its factor 2", "rs_ocp/costs.py",
           "out.lu[:] = 2.0 * self.weight * (u - self.reference)", "out.lu[:] = self.weight * (u - self.reference)",
           ("tests/test_cost_derivatives.py", "tests/test_backend_conformance.py")),
    Mutant("frame cost gradient off by 1e-4", "rs_ocp/costs.py",
           "out.lx[:nv] = 2.0 * self.weight * jac.T @ r", "out.lx[:nv] = 2.0 * self.weight * jac.T @ r * (1 + 1e-4)",
           ("tests/test_cost_derivatives.py",)),
    Mutant("a result's trajectory not checked against its json", "rs_ocp/result.py",
           'or _digest(xs, us) != expected.get("sha256")):', "):",
           ("tests/test_robustness.py", "tests/test_nothing_lost.py")),
    Mutant("save replaces the npz before the json is written", "rs_ocp/result.py",
           'npz = _write_temporary(directory / "trajectory.npz", lambda f: np.savez(f, xs=xs, us=us',
           'write_atomic(directory / "trajectory.npz", lambda f: np.savez(f, xs=xs, us=us))\n'
           '        npz = _write_temporary(directory / "trajectory.npz", lambda f: np.savez(f, xs=xs, us=us',
           ("tests/test_nothing_lost.py", "tests/test_robustness.py")),
    Mutant("impulses applied 2.5 times over", "rs_ocp/dynamics/pinocchio_step.py",
           "v_next = v_free + cfg.minv @ (cfg.J.T @ lam)\n", "v_next = v_free + 2.5 * cfg.minv @ (cfg.J.T @ lam)\n",
           ("tests/test_energy.py", "tests/test_backend_conformance.py")),
    Mutant("augmented Lagrangian: inequality multipliers not clipped at zero", "rs_ocp/solvers/augmented_lagrangian.py",
           "np.maximum(lam + self.penalty * g, 0.0)", "lam + self.penalty * g", ("tests/test_constraints.py",)),
    Mutant("augmented Lagrangian: curvature of inactive inequality rows kept", "rs_ocp/solvers/augmented_lagrangian.py",
           "np.where(shifted > 0, mu, 0.0)", "np.full(len(g), mu)", ("tests/test_constraints.py",)),
    Mutant("frame height bound: Jacobian on the wrong axis", "rs_ocp/constraints.py",
           "gx[r, :jac.shape[1]] = s * jac[self.axis]", "gx[r, :jac.shape[1]] = s * jac[(self.axis + 1) % 3]",
           ("tests/test_constraints.py",)),
    Mutant("frame velocity: rotation term of its Jacobian dropped", "rs_ocp/constraints.py",
           "gq = rotation @ (np.asarray(dv_dq)[:3] - pin.skew(local) @ angular)",
           "gq = rotation @ np.asarray(dv_dq)[:3]",
           ("tests/test_constraints.py",)),
    Mutant("Ipopt constraint rows: inequalities bound as equalities", "rs_ocp/solvers/multiple_shooting.py",
           "self.lbg[r:r + c.dim] = -np.inf", "self.lbg[r:r + c.dim] = 0.0", ("tests/test_constraints.py",)),
    Mutant("success ignores the constraint tolerance", "rs_ocp/problem.py",
           "if self.constraints and not self.max_violation(xs, us) <= self.constraint_tol:",
           "if False:", ("tests/test_constraints.py",)),
    Mutant("closed loop without its feedback", "rs_ocp/result.py",
           "us[t] = np.clip(self.us[t] + gains[t] @ state.difference(self.xs[t], xs[t]), lower, upper)",
           "us[t] = np.clip(self.us[t], lower, upper)", ("tests/test_constraints.py",)),
    Mutant("first success counted one iteration late", "rs_ocp/solvers/_continuation.py",
           "self.first_success = len(self.history)", "self.first_success = len(self.history) + 1",
           ("tests/test_multistart.py", "tests/test_time_shift.py", "tests/test_control_scaling.py")),
    Mutant("multi-start: the best start by cost alone, its criterion ignored", "rs_ocp/multistart.py",
           "return (not r.success, cost, k)", "return (cost, k)", ("tests/test_multistart.py",)),
    Mutant("multi-start: every start on the solve's own seed", "rs_ocp/multistart.py",
           "return int(np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(1)[0])", "return seed",
           ("tests/test_multistart.py",)),
    Mutant("multi-start: workers' solves not held to one thread", "rs_ocp/workers.py",
           'return 1 if getattr(_IN_TASK, "active", False) else machine_cores()', "return machine_cores()",
           ("tests/test_threads.py", "tests/test_parallel.py", "tests/test_multistart.py")),
    Mutant("global search: its polish taken even where it ranks after the solve's own",
           "rs_ocp/solvers/polish_search.py",
           "improved = standing(problem, polished) < standing(problem, result)", "improved = True",
           ("tests/test_time_shift.py", "tests/test_control_scaling.py", "tests/test_stop_release.py")),
    Mutant("global search: candidates ranked by cost, the criterion ignored", "rs_ocp/solvers/polish_search.py",
           "return (not r.success, problem.rank(r.cost, r.max_violation))",
           "return (problem.rank(r.cost, r.max_violation),)",
           ("tests/test_time_shift.py", "tests/test_control_scaling.py", "tests/test_stop_release.py")),
    Mutant("global search: its first success counted from its own start", "rs_ocp/solvers/polish_search.py",
           'out.extra["first_success"] = result.iterations + search["first_success"]',
           'out.extra["first_success"] = search["first_success"]',
           ("tests/test_time_shift.py", "tests/test_control_scaling.py", "tests/test_stop_release.py")),
    Mutant("global search: a polish of another problem counted as its first success",
           "rs_ocp/solvers/polish_search.py",
           'if judged and self.first_success is None and r.extra.get("first_success") is not None:',
           'if self.first_success is None and r.extra.get("first_success") is not None:',
           ("tests/test_stop_release.py",)),
    Mutant("time shift: advanced controls padded with the first control", "rs_ocp/solvers/time_shift.py",
           "return np.concatenate([us[shift:], np.repeat(us[-1:], shift, axis=0)])",
           "return np.concatenate([us[shift:], np.repeat(us[:1], shift, axis=0)])", ("tests/test_time_shift.py",)),
    Mutant("time shift: the golden section keeps the wrong side", "rs_ocp/solvers/time_shift.py",
           "if key(c) <= key(d):", "if key(c) > key(d):", ("tests/test_time_shift.py",)),
    Mutant("control scaling: every channel's factor applied to the first", "rs_ocp/solvers/control_scaling.py",
           "us[:, channel] *= factor", "us[:, 0] *= factor", ("tests/test_control_scaling.py",)),
    Mutant("stop release: the stops the start rests on released too", "rs_ocp/solvers/stop_release.py",
           "if np.isfinite(bound) and reached[1:].any() and not reached[0]:",
           "if np.isfinite(bound) and reached[1:].any():", ("tests/test_stop_release.py",)),
    Mutant("stop release: the other side of the joint released", "rs_ocp/solvers/stop_release.py",
           'limits[name] = (-np.inf, upper) if side == "lower" else (lower, np.inf)',
           'limits[name] = (lower, np.inf) if side == "lower" else (-np.inf, upper)', ("tests/test_stop_release.py",)),
    Mutant("derived defaults: a first noise that blows the system up not backed off", "rs_ocp/defaults.py",
           "        eps0 /= 2.0", "        eps0 /= 1.0", ("tests/test_never_worse.py",)),
    Mutant("derived defaults: the first noise not capped by the control bounds", "rs_ocp/defaults.py",
           "        if cap < eps0:", "        if False:", ("tests/test_symbolic.py", "tests/test_never_worse.py")),
    Mutant("exact NLP: a node's samples averaged over M + 1", "rs_ocp/solvers/exact_nlp.py",
           "average = ca.DM(np.kron(np.eye(N), np.full((M, 1), 1.0 / M)))",
           "average = ca.DM(np.kron(np.eye(N), np.full((M, 1), 1.0 / (M + 1))))", ("tests/test_exact_nlp.py",)),
]

CPP_MUTANTS = [
    Mutant("compiled estimator averages the control Jacobians over M + 1 samples", "core/smoothing.cpp",
           "const MatrixXd fu_mean = fu_sum / static_cast<double>(M);",
           "const MatrixXd fu_mean = fu_sum / static_cast<double>(M + 1);",
           ("tests/test_backend_conformance.py", "tests/test_smoothing.py")),
    Mutant("sliding contact friction opposes the slip: sign flipped (compiled)", "core/constraints.cpp",
           "> vel_tol && lam[x] * c[x] + lam[y] * c[y] < 0.0)) {",
           "> vel_tol && lam[x] * c[x] + lam[y] * c[y] > 0.0)) {",
           ("tests/test_ncp_step.py", "tests/test_backend_conformance.py", "tests/test_jacobian_properties.py")),
    Mutant("early stop keeps PGS's unfinished impulses when the polish rejects them", "core/step.cpp",
           "if (polish(cfg, g, sol, search ? kMaxModeSystems : 1)) return;",
           "polish(cfg, g, sol, search ? kMaxModeSystems : 1); return;",
           ("tests/test_contact_solve.py", "tests/test_backend_conformance.py")),
    Mutant("contact solve: a step whose PGS ran to its cap not counted", "core/step.cpp",
           "    counts_.at_cap += sol.iterations >= max_iter_;", "    counts_.at_cap += 0;",
           ("tests/test_contact_solve.py",)),
    Mutant("Newton on the sliding contacts accepts a residual a million times too large", "core/mode_system.cpp",
           "<= kResidualRounding * scale;", "<= 1e6 * kResidualRounding * scale;",
           ("tests/test_backend_conformance.py", "tests/test_jacobian_properties.py")),
]


def build_core(src: Path, work: Path, tree: Path = ROOT) -> str:
    """Build the compiled core of the project copy whose sources are ``src`` (build files from ``tree``) and put
    it in src/rs_ocp ("" when built, else why not)."""
    project = work / "project"
    if project.exists():
        shutil.rmtree(project)
    project.mkdir()
    for name in ("pyproject.toml", "CMakeLists.txt", "README.md"):
        shutil.copy2(tree / name, project / name)
    shutil.copytree(src, project / "src")
    wheels = work / "wheels"
    shutil.rmtree(wheels, ignore_errors=True)
    run = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(project)],
                         capture_output=True, text=True, timeout=1800)
    if run.returncode != 0:
        return "the mutant does not build: " + (run.stderr.strip().splitlines() or ["?"])[-1]
    import zipfile

    for wheel in wheels.glob("*.whl"):
        with zipfile.ZipFile(wheel) as z:
            for name in z.namelist():
                if name.startswith("rs_ocp/_core") and name.endswith(".so"):
                    for old in (src / "rs_ocp").glob("_core*.so"):
                        old.unlink()
                    (src / "rs_ocp" / Path(name).name).write_bytes(z.read(name))
                    return ""
    return "no compiled core in the wheel"


def run_mutant(mutant: Mutant, work: Path, tree: Path = ROOT, core: Path | None = None,
               timeout: float = 900.0) -> dict:
    """Apply ``mutant`` to a fresh copy of ``tree``/src under ``work`` and run its tests that ``tree`` has, with
    the compiled core ``core`` (default: the installed package's): dict(name, caught, by); caught is None where
    the mutant does not apply there, True with by "timed out: ..." where its tests run past ``timeout``
    seconds."""
    src = work / "src"
    if src.exists():
        shutil.rmtree(src)
    shutil.copytree(tree / "src", src, ignore=shutil.ignore_patterns("__pycache__"))
    if not list((src / "rs_ocp").glob("_core*.so")):
        cores = [core] if core else (Path(sysconfig.get_paths()["platlib"]) / "rs_ocp").glob("_core*.so")
        for so in cores:
            shutil.copy2(so, src / "rs_ocp" / so.name)
    target = src / mutant.path
    text = target.read_text() if target.exists() else ""
    if text.count(mutant.before) != 1:
        return dict(name=mutant.name, caught=None, by=f"n/a: the text to replace occurs {text.count(mutant.before)} "
                                                      f"times in {mutant.path}")
    tests = [t for t in mutant.tests if (tree / t).exists()] or ["tests"]   # none of them there: its whole suite
    target.write_text(text.replace(mutant.before, mutant.after))
    if mutant.path.startswith("core/"):
        why = build_core(src, work, tree)
        if why:
            return dict(name=mutant.name, caught=None, by=why)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(src), os.environ.get("PYTHONPATH", "")]))
    try:
        run = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                             cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:   # counted as caught, as mutation tools do: the suite would not end
        return dict(name=mutant.name, caught=True, by=f"timed out: its tests ran past {timeout:g} s")
    failed = [line.split(" ")[1] for line in run.stdout.splitlines() if line.startswith("FAILED ")]
    return dict(name=mutant.name, caught=run.returncode != 0, by=failed[0] if failed else
                ("" if run.returncode == 0 else f"exit {run.returncode}"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=None, help="run only the mutants whose name contains this")
    parser.add_argument("--out", default="rs_ocp_out/mutation.json")
    parser.add_argument("--cpp", action="store_true", help="the mutants of the C++ core (each built: minutes)")
    parser.add_argument("--timeout", type=float, default=900.0,
                        help="seconds a mutant's tests may run; past them it counts as caught (timed out)")
    parser.add_argument("--tree", type=Path, default=ROOT, help="the checkout whose src/ and tests/ are mutated "
                                                                "and run (default: this one)")
    parser.add_argument("--table", nargs=2, type=Path, metavar=("BEFORE", "AFTER"),
                        help="print two saved outcomes side by side as a markdown table, and stop")
    args = parser.parse_args(argv)
    if args.table:
        print(side_by_side(*(json.loads(p.read_text()) for p in args.table)))
        return 0
    mutants = [m for m in (CPP_MUTANTS if args.cpp else MUTANTS) if args.only is None or args.only in m.name]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        core = None
        if args.tree != ROOT and not args.cpp:   # that tree's Python runs with its own compiled core
            base = Path(tmp) / "base"
            shutil.copytree(args.tree / "src", base, ignore=shutil.ignore_patterns("__pycache__", "_core*.so"))
            why = build_core(base, Path(tmp), args.tree)
            if why:
                raise SystemExit(f"--tree: {why}")
            core = next((base / "rs_ocp").glob("_core*.so"))
        for mutant in mutants:
            row = run_mutant(mutant, Path(tmp), args.tree, core, args.timeout)
            rows.append(row)
            print(f"{'CAUGHT' if row['caught'] else 'MISSED' if row['caught'] is False else 'ERROR '}  "
                  f"{row['name']}  {row['by']}", flush=True)
    print(f"{sum(bool(r['caught']) for r in rows)} of {len(rows)} mutants caught")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1))
    return 0 if all(r["caught"] for r in rows) else 1


def side_by_side(before: list[dict], after: list[dict]) -> str:
    """A markdown table of two outcomes of the mutation check (rows matched by mutant name)."""
    def cell(row):
        if row is None or row["caught"] is None:
            return "n/a" + (f" ({row['by'][5:]})" if row and row["by"].startswith("n/a: ") else "")
        return f"caught: `{row['by']}`" if row["caught"] else "**missed**"

    old = {r["name"]: r for r in before}
    lines = ["| mutant | before | after |", "|---|---|---|"]
    lines += [f"| {r['name']} | {cell(old.get(r['name']))} | {cell(r)} |" for r in after]
    counts = [sum(bool(r and r["caught"]) for r in rows) for rows in (before, after)]
    lines.append(f"| **caught** | {counts[0]} of {len(before)} | {counts[1]} of {len(after)} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
