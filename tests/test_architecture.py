"""The package's architecture, stated once: ``LAYERS`` below is the source (docs point here).

``LAYERS`` lists every module of ``mjx_mppi``, lowest first, package by package (each package's
modules together, its ``__init__`` last). A module may import only modules listed before it,
at the top or inside a function (a lazy import is still a dependency), so the graph has no
cycle and no upward import. Across modules no private name is imported or read (a private
*module* of the package is fine: it is where a name lives). The packages, lowest first:

- the foundation (``_errors``, ``_validate``, ...): errors and checks everything shares;
- ``tasks``: the problem (MJCF scene, start, cost, constraints) and its builders;
- ``sim``: batched MJX rollouts of a task;
- ``core``: the paper's method: free energy, families, the algorithms, step sizes, the planner;
- ``mpc``: the closed loop on a C MuJoCo or MJX plant;
- ``baselines``: the QP optimum and finite differences (cvxpy, the ``qp`` extra);
- ``recording``: Rerun recordings (rerun-sdk, the ``record`` extra);
- ``_settings`` and ``cli``: the application (task files' [planner]/[mpc] tables, the command);
- ``mjx_mppi`` itself (the public names) and ``_compat`` (0.1's names, warning).

The library below the application never imports rerun, tqdm, cvxpy or matplotlib; a package's
``__init__`` imports nothing but ``mjx_mppi._lazy`` (its names resolve on first use), each
public name has one import path (the ``__all__``s are disjoint) and resolves to the module
that defines it.
"""

from __future__ import annotations

import ast
import functools
import importlib
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "mjx_mppi"

LAYERS = [
    # the foundation
    "_errors",
    "_lazy",
    "_mjx",
    "_validate",
    "_memory",
    "_outputs",
    # tasks: the problem
    "tasks._backend",
    "tasks._distance_box",
    "tasks._distance",
    "tasks._collision",
    "tasks._terms",
    "tasks._checks",
    "tasks._protocol",
    "tasks._model_check",
    "tasks._randomize",
    "tasks._task",
    "tasks._file",
    "tasks",
    # sim: batched rollouts
    "sim._devices",
    "sim._rollout",
    "sim",
    # core: the method
    "core._free_energy",
    "core._types",
    "core._families",
    "core._learned_sigma",
    "core._splines",
    "core._plan",
    "core._deadline",
    "core._step_size",
    "core._config",
    "core.algorithms._base",
    "core.algorithms._mppi",
    "core.algorithms._learned",
    "core.algorithms._cov_adapt",
    "core.algorithms._cem",
    "core.algorithms._predictive",
    "core.algorithms._registry",
    "core.algorithms",
    "core._sizes",
    "core._arguments",
    "core._planner",
    "core",
    # mpc: the closed loop
    "mpc._config",
    "mpc._episode",
    "mpc._mjx_plant",
    "mpc._realtime",
    "mpc._loop",
    "mpc",
    # baselines: the paper's references
    "baselines._baselines",
    "baselines",
    # recording: Rerun
    "recording._blueprint",
    "recording._columns",
    "recording._read",
    "recording._file",
    "recording._checks",
    "recording._samples",
    "recording._state",
    "recording._scene",
    "recording._recorder",
    "recording",
    # the application
    "_settings",
    "cli._interrupts",
    "cli._parser",
    "cli._summary",
    "cli._reproduce",
    "cli._programs",
    "cli._setup",
    "cli._main",
    "cli.__main__",
    "cli",
    # the public face, and 0.1's names for one release
    "",
    "_compat",
    "_compat.families",
    "_compat.model_check",
    "_compat.randomize",
    "_compat.record",
    "_compat.record_read",
]
# The library: every module below the baselines (foundation, tasks, sim, core, mpc).
LIBRARY = LAYERS[: LAYERS.index("baselines._baselines")]
APPLICATION_ONLY = ("rerun", "tqdm", "cvxpy", "matplotlib")
PACKAGES = ["", "tasks", "sim", "core", "core.algorithms", "mpc", "baselines", "recording", "cli"]


def _name(path: Path) -> str:
    """``tasks._task`` for mjx_mppi/tasks/_task.py, ``tasks`` for its __init__, ``""`` for the
    top."""
    parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@functools.cache
def _sources() -> dict[str, ast.Module]:
    """Every module's syntax tree, parsed once per session (the parametrized tests share it)."""
    return {_name(p): ast.parse(p.read_text(), str(p)) for p in sorted(PACKAGE.rglob("*.py"))}


def _is_module(name: str) -> bool:
    path = PACKAGE.joinpath(*name.split(".")) if name else PACKAGE
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _imports(tree: ast.Module, here: str = "") -> list[tuple[int, str, list[str]]]:
    """(line, mjx_mppi module imported, names taken from it) for every import in the tree; a
    ``from package import module`` counts as an import of the module."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            if node.module != "mjx_mppi" and not node.module.startswith("mjx_mppi."):
                continue
            base = node.module.removeprefix("mjx_mppi").lstrip(".")
            plain = [a.name for a in node.names if not _is_module(f"{base}.{a.name}".lstrip("."))]
            found += [
                (node.lineno, f"{base}.{a.name}".lstrip("."), [])
                for a in node.names
                if _is_module(f"{base}.{a.name}".lstrip("."))
            ]
            if plain:
                found.append((node.lineno, base, plain))
        elif isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{here}:{node.lineno}: relative import; write mjx_mppi.<module>")
        elif isinstance(node, ast.Import):
            found += [
                (node.lineno, a.name.removeprefix("mjx_mppi").lstrip("."), [])
                for a in node.names
                if a.name == "mjx_mppi" or a.name.startswith("mjx_mppi.")
            ]
    return found


def _module_aliases(tree: ast.Module) -> dict[str, str]:
    """Local names bound to mjx_mppi modules (``from mjx_mppi.core import _free_energy as fe``)."""
    aliases = {}
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.ImportFrom)
            and node.module
            and node.module.split(".")[0] == "mjx_mppi"
        ):
            base = node.module.removeprefix("mjx_mppi").lstrip(".")
            for a in node.names:
                if _is_module(f"{base}.{a.name}".lstrip(".")):
                    aliases[a.asname or a.name] = f"{base}.{a.name}".lstrip(".")
    return aliases


def _violations(name: str, tree: ast.Module, order: list[str]) -> list[str]:
    """What module ``name`` breaks of the layering (``order``: LAYERS) and the privacy rule."""
    found, rank = [], {m: i for i, m in enumerate(order)}
    for line, imported, names in _imports(tree, name):
        if imported not in rank:
            found.append(f"{name}:{line} imports mjx_mppi.{imported}, which LAYERS does not list")
        elif rank[imported] >= rank[name]:
            found.append(
                f"{name}:{line} imports mjx_mppi.{imported or '(top)'}, listed at or above it in "
                "LAYERS"
            )
        private = [n for n in names if n.startswith("_")]
        if private:
            found.append(f"{name}:{line} imports private names {private} from mjx_mppi.{imported}")
    aliases = _module_aliases(tree)
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
        ):
            target = f"{aliases[node.value.id]}.{node.attr}"
            if (
                node.attr.startswith("_")
                and not node.attr.startswith("__")
                and not _is_module(target)
            ):
                found.append(
                    f"{name}:{node.lineno} reads {node.value.id}.{node.attr}, a private name"
                )
    return found


def _third_party(tree: ast.Module) -> set[str]:
    """The top-level names of the packages a module imports (lazily too)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module.split(".")[0])
    return names


def test_layers_lists_every_module_once_package_by_package():
    assert len(LAYERS) == len(set(LAYERS)), "a module is listed twice in LAYERS"
    assert set(LAYERS) == set(_sources()), (
        f"LAYERS must list exactly the modules: missing {sorted(set(_sources()) - set(LAYERS))}, "
        f"gone {sorted(set(LAYERS) - set(_sources()))}"
    )
    blocks = [m.split(".")[0] if "." in m or m in PACKAGES + ["_compat"] else "." for m in LAYERS]
    seen = []
    for block in blocks:
        if not seen or seen[-1] != block:
            assert block == "." or block not in seen, (
                f"package {block} is split in LAYERS; keep its modules together"
            )
            seen.append(block)
    for package in (
        "tasks",
        "sim",
        "core",
        "core.algorithms",
        "mpc",
        "baselines",
        "recording",
        "cli",
    ):
        inside = [i for i, m in enumerate(LAYERS) if m.startswith(package + ".")]
        assert LAYERS.index(package) > max(inside), (
            f"{package}'s __init__ must come after its modules"
        )


@pytest.mark.parametrize("name", LAYERS)
def test_a_module_imports_only_modules_below_it_and_no_private_names(name):
    assert _violations(name, _sources()[name], LAYERS) == []


@pytest.mark.parametrize("name", LIBRARY)
def test_the_library_never_imports_an_application_dependency(name):
    used = _third_party(_sources()[name]) & set(APPLICATION_ONLY)
    assert not used, (
        f"mjx_mppi.{name} imports {sorted(used)}: only recording, baselines and the cli may"
    )


def _direct_mjx_imports(tree: ast.Module) -> list[int]:
    """Lines that import mujoco.mjx (or a module in it) in a scope where no ``import_mjx()``
    call comes first: there the first import of MJX could print its warp lines on stdout."""
    bad = []
    scopes = [tree] + [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)]
    for scope in scopes:
        quiet = [
            n.lineno
            for n in ast.walk(scope)
            if isinstance(n, ast.Call) and getattr(n.func, "id", None) == "import_mjx"
        ]
        for node in ast.walk(scope):
            if isinstance(node, ast.ImportFrom):
                direct = (node.module or "").startswith("mujoco.mjx") or (
                    node.module == "mujoco" and any(a.name == "mjx" for a in node.names)
                )
            elif isinstance(node, ast.Import):
                direct = any(a.name.startswith("mujoco.mjx") for a in node.names)
            else:
                continue
            if direct and not any(line < node.lineno for line in quiet):
                bad.append(node.lineno)
    return sorted(set(bad))


@pytest.mark.parametrize("name", [n for n in LAYERS if n != "_mjx"])
def test_mjx_is_imported_only_through_the_quiet_import(name):
    lines = _direct_mjx_imports(ast.parse(_sources()[name]))
    assert not lines, f"mjx_mppi.{name}:{lines} imports mujoco.mjx before _mjx.import_mjx()"


def test_the_mjx_import_check_flags_a_direct_import():
    assert _direct_mjx_imports(ast.parse("def f():\n    from mujoco import mjx\n")) == [2]
    assert _direct_mjx_imports(ast.parse("import mujoco.mjx\n")) == [1]
    fine = "def f():\n    mjx = import_mjx()\n    from mujoco.mjx import warp\n"
    assert _direct_mjx_imports(ast.parse(fine)) == []


def _lazy_table(tree: ast.Module) -> dict[str, str]:
    """A package ``__init__``'s ``lazy_exports`` table: public name -> relative module."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "lazy_exports":
            return ast.literal_eval(node.args[1])
    return {}


@pytest.mark.parametrize("package", PACKAGES)
def test_a_package_init_imports_nothing_but_lists_its_names(package):
    """``import mjx_mppi.core`` imports no JAX: the ``__init__`` imports only ``_lazy``, and each
    name it lists is defined by a module of its own package (the top level's: any package)."""
    tree = _sources()[package]
    imported = {m for _, m, _ in _imports(tree, package)}
    assert imported <= {"_lazy"}, f"mjx_mppi.{package} imports {imported - {'_lazy'}}"
    for public, module in _lazy_table(tree).items():
        target = f"{package}{module}".lstrip(".")
        assert package == "" or target.startswith(package + "."), (
            f"{package}.{public} lives outside it: {target}"
        )
        assert public in dir(importlib.import_module(f"mjx_mppi.{target}")), (
            f"{target} does not define {public}"
        )


def test_each_public_name_has_one_import_path():
    owners: dict[str, list[str]] = {}
    for package in PACKAGES:
        module = importlib.import_module(f"mjx_mppi.{package}".rstrip("."))
        for public in getattr(module, "__all__", []):
            owners.setdefault(public, []).append(f"mjx_mppi.{package}".rstrip("."))
            getattr(module, public)  # resolves
    assert {k: v for k, v in owners.items() if len(v) > 1} == {}


def test_the_checks_catch_an_upward_import_a_private_name_and_an_unlisted_module():
    """The walker itself, on synthetic modules: a lazy upward import (the task importing the
    planner), a private name imported or read, a cycle (two modules each importing the other:
    one of them imports upward) and a module LAYERS does not know."""
    lazy_up = ast.parse("def f():\n    from mjx_mppi.core._planner import Planner\n")
    assert _imports(lazy_up) == [(2, "core._planner", ["Planner"])]
    assert _violations("tasks._task", lazy_up, LAYERS) == [
        "tasks._task:2 imports mjx_mppi.core._planner, listed at or above it in LAYERS"
    ]
    private = ast.parse(
        "from mjx_mppi.core._planner import _select_logged\nfrom mjx_mppi.core import _free_energy "
        "as fe\n"
        "fe._clip(1)\n"
    )
    assert _violations("mpc._loop", private, LAYERS) == [
        "mpc._loop:1 imports private names ['_select_logged'] from mjx_mppi.core._planner",
        "mpc._loop:3 reads fe._clip, a private name",
    ]
    order = ["a", "b"]
    a, b = ast.parse("import mjx_mppi.b\n"), ast.parse("import mjx_mppi.a\n")
    assert _violations("a", a, order) == ["a:1 imports mjx_mppi.b, listed at or above it in LAYERS"]
    assert _violations("b", b, order) == []
    assert _violations("tasks._task", ast.parse("import mjx_mppi.nowhere\n"), LAYERS) == [
        "tasks._task:1 imports mjx_mppi.nowhere, which LAYERS does not list"
    ]
    assert _third_party(ast.parse("def f():\n    import rerun.blueprint as rrb\n")) == {"rerun"}
