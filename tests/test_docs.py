"""The documentation: its code runs, and the site builds with --strict."""

import os
import re
import subprocess
import sys
from decimal import Decimal
from pathlib import Path

import pytest

import problems

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["index.md", "tutorials/new_problem.md", "tutorials/direct_vs_ddp.md", "tutorials/symbolic.md",
         "tutorials/constraints.md"]


@pytest.mark.parametrize("page", PAGES)
def test_page_code_runs(page, tmp_path):
    """The page's code blocks, in order, as one script in a fresh interpreter, as a reader would run them
    (a fresh process: nothing imported by other tests can make a missing import pass)."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / page).read_text(), re.S)
    assert blocks, f"{page} has no code"
    script = tmp_path / "page.py"
    script.write_text("\n".join(blocks))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT / "examples"),   # friction_systems
                                                                    os.environ.get("PYTHONPATH")])))
    run = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, env=env,
                         timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    out = run.stdout
    if page == "index.md":
        assert out.startswith("False 8.0 True")
    if page == "tutorials/new_problem.md":
        assert "classical DDP: False" in out and "RDDP: True" in out
    if page == "tutorials/symbolic.md":
        assert "classical DDP: False 1 iteration(s)" in out and "RDDP: True" in out and "R-Ipopt: True" in out
        assert "pendulum classical DDP: False RDDP on seeds 0-2: [True, True, True]" in out
        wins = re.search(r"cartpole classical DDP: False RDDP on seeds 0-2: \[(.*)\]", out).group(1)
        assert wins.count("True") >= 2
    if page == "tutorials/constraints.md":
        costs = {name: float(c) for name, c in re.findall(r"(Ipopt|DDP): success True, cost ([\d.]+)", out)}
        assert len(costs) == 2 and abs(costs["DDP"] - costs["Ipopt"]) < 1e-4 * costs["Ipopt"]
        assert (tmp_path / "constraint_margins.png").stat().st_size > 0
        iterations = re.search(r"from its own Result: (\d+) iterations \(cold: (\d+)\)", out).groups()
        assert int(iterations[0]) < int(iterations[1]) / 2
    if page == "tutorials/direct_vs_ddp.md":
        costs = [float(c) for c in re.findall(r"same frozen smoothing: DDP ([\d.]+), Ipopt ([\d.]+)", out)[0]]
        assert abs(costs[0] - costs[1]) < 1e-2 * costs[0]


def test_every_problem_has_its_page_in_the_navigation():
    nav = (ROOT / "mkdocs.yml").read_text()
    for name in problems.names():
        page = ROOT / "docs" / "problems" / f"{name}.md"
        assert page.exists(), f"no page for problem {name!r}"
        assert f"problems/{name}.md" in nav and f"]({name}.md)" in (page.parent / "index.md").read_text()
        for image in re.findall(r"!\[[^]]*\]\(([^)]+)\)", page.read_text()):
            assert (page.parent / image).resolve().exists(), f"{page.name}: missing figure {image}"



def _defaults_table(page: Path) -> dict[str, tuple[str, str]]:
    """The rows of a problem page's "## Defaults" table: setting -> (RDDP cell, R-Ipopt cell), with the header
    row as "setting"."""
    section = page.read_text().split("## Defaults", 1)[1].split("\n## ", 1)[0]
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in section.splitlines()
            if line.startswith("|") and not line.startswith("|---")]
    return {r[0]: (r[1], r[2]) for r in rows}


def _numbers(cell: str, count: int) -> list[str]:
    """The first ``count`` numbers written in a table cell, as written."""
    found = re.findall(r"-?\d+(?:\.\d+)?(?:e-?\d+)?", cell)
    assert len(found) >= count, cell
    return found[:count]


def _as_printed(written: str, value: float) -> bool:
    """Whether ``written`` is ``value`` to the digits it shows (within half a unit of its last digit)."""
    exponent = Decimal(written).as_tuple().exponent
    return abs(float(written) - value) <= 0.5 * 10.0 ** exponent * (1 + 1e-9)


@pytest.mark.parametrize("name", problems.names())
def test_each_problem_pages_defaults_and_best_known_are_the_codes(name):
    """Every number of a page's defaults table (to the digits printed), the Hessian, the polish and the
    searches of the 'then' row, against problem.defaults as the solvers resolve them (SolverDefaults.schedule_for);
    the page's best known true cost, against problems.BEST_KNOWN (what the studies measure gaps against)."""
    problem = problems.make(name)
    page = ROOT / "docs" / "problems" / f"{name}.md"
    best = re.search(r"Best known true cost: \*\*([\d.e-]+)\*\*", page.read_text()).group(1)
    assert float(best) == problems.BEST_KNOWN[name][0], f"{name}: the page's best known {best}"
    table = _defaults_table(page)
    d = problem.defaults
    hessian = getattr(d.ipopt.options, "hessian", "gauss-newton")
    assert f"{hessian} Hessian" in table["setting"][1]
    for column, method in enumerate(("ddp", "ipopt")):
        s, m = d.schedule_for("adaptive", method), d.for_method(method)
        expected = {"first noise eps0 / last eps_min": [s.eps0, s.eps_min],
                    "precision alpha0 / alpha_min": [s.alpha0, s.alpha_min],
                    "rho, gamma (noise and precision divided by)": [s.rho, s.gamma],
                    "samples M": [m.samples],
                    "iterations: all / per sub-problem / warm-up": [m.max_iter, m.max_iter_per_level, s.warmup_iters],
                    "redraws, polish on the true problem": [s.redraws]}
        for setting, values in expected.items():
            written = _numbers(table[setting][column], len(values))
            assert all(map(_as_printed, written, values)), f"{name}, {method}: {setting} {written} != {values}"
        polish = table["redraws, polish on the true problem"][column].split(",", 1)[1].strip()
        assert polish.startswith("yes" if s.polish else "no"), f"{name}: polish {polish!r}"
    search = d.ddp.options.time_shift_settings if d.ddp.options is not None else None
    scaling = d.ddp.options.control_scaling_settings if d.ddp.options is not None else None
    then = table.get("then", ("-", "-"))[0]
    assert ("time-shift search" in then) == (search is not None), f"{name}: 'then' row {then!r}"
    assert ("control-scaling search" in then) == (scaling is not None), f"{name}: 'then' row {then!r}"
    if search is not None:
        assert ("golden section" in then) == (search.search == "golden"), f"{name}: 'then' row {then!r}"


def test_site_builds_strict(tmp_path):
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path / "site")],
                         cwd=ROOT, capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert (tmp_path / "site" / "api" / "index.html").read_text().count("rs_ocp.solve") > 0
