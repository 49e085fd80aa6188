"""The scripts in scripts/ against the library they call: every name they import from
``mjx_mppi``, ``benchmarks`` or a sibling script exists (imports inside functions included, where
the heavy ones are), and every command-line script prints its usage and exits 0 on ``--help``.

The experiments themselves take minutes to hours and run outside CI; these checks catch the
usual way a script rots, an import of a name the library no longer has, without running one.
"""

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ROOT / "scripts"
SOURCES = sorted(SCRIPTS.glob("*.py")) + sorted((SCRIPTS / "benchmarks").glob("*.py"))
COMMANDS = [p for p in sorted(SCRIPTS.glob("*.py")) if 'if __name__ == "__main__"' in p.read_text()]
LOCAL = {"mjx_mppi", "benchmarks", *(p.stem for p in SCRIPTS.glob("*.py"))}


def _project_imports(path: Path) -> list[tuple[int, str, str | None]]:
    """(line, module, name or None for ``import module``) of every import of a project module in
    ``path``: absolute ``from X import Y`` / ``import X`` with X under ``LOCAL``, and relative
    imports inside scripts/benchmarks resolved to ``benchmarks.X``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                module = "benchmarks" + (f".{module}" if module else "")
            if module.split(".")[0] in LOCAL:
                found += [
                    (node.lineno, module, alias.name) for alias in node.names if alias.name != "*"
                ]
        elif isinstance(node, ast.Import):
            found += [
                (node.lineno, alias.name, None)
                for alias in node.names
                if alias.name.split(".")[0] in LOCAL
            ]
    return found


def test_the_walk_finds_imports_inside_functions():
    imports = {(module, name) for _, module, name in _project_imports(SCRIPTS / "spline_table.py")}
    assert {
        ("mjx_mppi", "run_mpc"),
        ("benchmarks.stats", "wilson"),
        ("benchmarks.machine", "machine_info"),
    } <= imports
    relative = {
        (module, name)
        for _, module, name in _project_imports(SCRIPTS / "benchmarks" / "children.py")
    }
    assert ("benchmarks.config", "XLA_FLAG_VARIANTS") in relative  # from .config import ...


@pytest.mark.parametrize("path", SOURCES, ids=[str(p.relative_to(SCRIPTS)) for p in SOURCES])
def test_every_name_a_script_imports_from_the_project_exists(path, monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPTS))
    missing = []
    for line, module, name in _project_imports(path):
        try:
            imported = importlib.import_module(module)
        except ImportError as exc:
            missing.append(f"line {line}: import {module}: {exc}")
            continue
        if name is not None and not hasattr(imported, name):
            try:
                importlib.import_module(f"{module}.{name}")
            except ImportError:
                missing.append(f"line {line}: from {module} import {name}")
    assert not missing, (
        f"{path.relative_to(ROOT)} imports what the project does not have: {missing}"
    )


HELP_ALL = """
import contextlib, io, runpy, sys
failed = []
for path in sys.argv[1:]:
    sys.argv = [path, "--help"]
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            runpy.run_path(path, run_name="__main__")
        failed.append(f"{path}: --help returned instead of exiting")
    except SystemExit as exc:
        if exc.code not in (0, None) or "usage:" not in out.getvalue():
            failed.append(f"{path}: exit {exc.code}, output {out.getvalue()[:200]!r}")
    except BaseException as exc:
        failed.append(f"{path}: {exc!r}")
print("\\n".join(failed))
"""


@pytest.mark.e2e
def test_every_command_line_script_prints_its_usage():
    assert len(COMMANDS) >= 15, (
        COMMANDS
    )  # the walk found the scripts (each one listed in the ids above)
    result = subprocess.run(
        [sys.executable, "-c", HELP_ALL, *map(str, COMMANDS)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert result.returncode == 0 and result.stdout.strip() == "", (
        result.stdout + result.stderr[-2000:]
    )


def _algorithm_comparison(out, run):
    return run(
        [
            sys.executable,
            str(SCRIPTS / "compare_algorithms.py"),
            "--part",
            "lqr",
            "--seeds",
            "2",
            "--lqr-steps",
            "2",
            "--out",
            str(out),
        ],
        text=True,
        timeout=600,
    )


@pytest.mark.e2e
@pytest.mark.job.with_args(_algorithm_comparison)
def test_the_algorithm_comparison_runs_its_lqr_part_end_to_end(job):
    """scripts/compare_algorithms.py (the published comparison), its LQR part at 2 seeds
    and 2 control steps: the record holds every method at the budget's split, each
    a finite gap above zero against the CVXPY optimum f* = 8.58375, and the markdown its table."""
    import json
    import math

    done, out = job
    assert done.returncode == 0, done.stderr[-3000:]
    lqr = json.loads((out / "algorithms_lqr.json").read_text())["lqr"]
    assert (
        lqr["f_star"] == pytest.approx(8.58375, abs=1e-5)
        and lqr["control_steps"] == 2
        and lqr["seeds"] == 2
    )
    methods = lqr["methods"]
    assert list(methods) == ["mppi_k1", "mppi_k10", "log_mppi", "cov_adapt", "cem", "predictive"]
    for key, method in methods.items():
        assert method["num_samples"] * method["iterations"] == lqr["budget"], key
        assert len(method["per_seed_final_gap"]) == 2 and all(
            0 < g < math.inf for g in method["per_seed_final_gap"]
        ), key
    table = (out / "algorithms_results.md").read_text()
    assert all(f"| {method['label']} |" in table for method in methods.values())
