"""The package's layers: the library (model, backends, smoothing, solvers, result) never imports the benchmark
package `problems` nor the application layer (cli, runs, studies, bench, plotting, baselines); importing
rs_ocp loads neither; `problems` uses only rs_ocp's public modules."""

import ast
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
APPLICATION = {"cli", "runs", "studies", "bench", "plotting", "baselines"}


def imported_modules(path: Path, package: tuple[str, ...]) -> set[str]:
    """Every module an import statement of ``path`` names (at any depth of the file), as absolute names."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = list(package[:len(package) - node.level + 1]) if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            out.add(module)
            out |= {f"{module}.{alias.name}" for alias in node.names}
    return out


def test_the_library_never_imports_problems_nor_the_application_layer():
    offenders = []
    for path in sorted((SRC / "rs_ocp").rglob("*.py")):
        parts = path.relative_to(SRC).with_suffix("").parts
        package = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
        if len(parts) > 1 and parts[1] in APPLICATION:
            continue
        for name in imported_modules(path, package):
            head = name.split(".")
            if head[0] == "problems" or (head[0] == "rs_ocp" and len(head) > 1 and head[1] in APPLICATION):
                offenders.append(f"{'/'.join(parts)} imports {name}")
    assert not offenders, offenders


def test_problems_use_only_public_modules_of_rs_ocp():
    private = [f"{path.name} imports {name}" for path in sorted((SRC / "problems").glob("*.py"))
               for name in imported_modules(path, ("problems",))
               if name.startswith("rs_ocp.") and any(p.startswith("_") for p in name.split(".")[1:])]
    assert not private, private


def test_importing_rs_ocp_loads_neither_problems_nor_the_application_layer():
    code = ("import sys, rs_ocp; print(sorted(m for m in sys.modules if m == 'problems' or m.startswith('problems.')"
            " or m.split('.')[:2] in [['rs_ocp', a] for a in %r]))" % sorted(APPLICATION))
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert run.stdout.strip() == "[]"
