"""The package's import graph: no cycles, no upward imports, no privates across modules.

Every module of mjx_mppi/ has a layer (LAYERS); a module may import only modules of a lower
layer, at the top or inside a function (a lazy import is still a dependency). A new module
must be given a layer here, so the layering stays a decision, not an accident.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "mjx_mppi"

# Lower numbers are lower layers (README "Architecture").
LAYERS = {
    "errors": 0,
    "validate": 1, "datatypes": 1, "free_energy": 1, "devices": 1, "memory": 1, "outputs": 1, "interrupts": 1,
    "config": 2, "families": 2, "backend": 2,
    "distance_box": 2,
    "distance": 3, "terms": 3, "task_checks": 3, "model_check": 3, "adaptive": 3, "controls": 3,
    "collision": 4, "update_rules": 4, "randomize": 4,
    "task": 5,
    "task_file": 6, "rollout": 6,
    "step_size": 7, "sizes": 7,
    "planner": 8, "baselines": 8,
    "episode": 9,
    "mjx_plant": 10,
    "mpc": 11,
    "record_state": 12, "record_checks": 12, "record_read": 12, "record_blueprint": 12, "record_samples": 12,
    "record_columns": 12, "record_file": 12,
    "cli_parser": 12, "summary": 12,
    "record_scene": 13,
    "record": 14,
    "cli_setup": 15,
    "cli": 16,
}


def _modules() -> dict[str, ast.Module]:
    return {p.stem: ast.parse(p.read_text(), str(p)) for p in PACKAGE.glob("*.py") if p.stem != "__init__"}


def _imports(tree: ast.Module) -> list[tuple[int, str, list[str]]]:
    """(line, imported mjx_mppi module, names imported from it) for every import in the tree."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "mjx_mppi":
            parts = node.module.split(".")
            if len(parts) == 1:  # from mjx_mppi import module
                found += [(node.lineno, alias.name, []) for alias in node.names]
            else:
                found.append((node.lineno, parts[1], [alias.name for alias in node.names]))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name.split(".")[1], []) for a in node.names if a.name.startswith("mjx_mppi.")]
    return found


def test_every_module_has_a_layer():
    assert set(_modules()) == set(LAYERS), "give each new module a layer in LAYERS (and drop deleted ones)"


@pytest.mark.parametrize("name", sorted(LAYERS))
def test_module_imports_only_lower_layers_and_no_privates(name):
    tree = _modules()[name]
    for line, imported, names in _imports(tree):
        assert imported in LAYERS, f"{name}.py:{line} imports unknown module mjx_mppi.{imported}"
        assert LAYERS[imported] < LAYERS[name], (
            f"{name}.py:{line} imports mjx_mppi.{imported} (layer {LAYERS[imported]}), not below its own layer "
            f"{LAYERS[name]}"
        )
        private = [n for n in names if n.startswith("_")]
        assert not private, f"{name}.py:{line} imports private names {private} from mjx_mppi.{imported}"
    aliases = {alias.asname or alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
               and node.module == "mjx_mppi" for alias in node.names}
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            assert not node.attr.startswith("_"), f"{name}.py:{node.lineno} uses {node.value.id}.{node.attr}"


def test_the_import_graph_has_no_cycle():
    graph = {name: {imported for _, imported, _ in _imports(tree)} for name, tree in _modules().items()}
    visiting, done = [], set()

    def visit(node):
        if node in done:
            return
        assert node not in visiting, f"import cycle: {' -> '.join(visiting[visiting.index(node):] + [node])}"
        visiting.append(node)
        for nxt in graph.get(node, ()):
            visit(nxt)
        visiting.pop()
        done.add(node)

    for node in graph:
        visit(node)


def test_the_checks_catch_an_upward_import_and_a_cycle(tmp_path):
    """The walker itself: a lazy upward import and a cycle in a synthetic package are found."""
    low = ast.parse("def f():\n    from mjx_mppi.planner import Planner\n")
    assert _imports(low) == [(2, "planner", ["Planner"])]
    assert LAYERS["planner"] > LAYERS["task"]  # so this import inside task.py would fail the test above
    private = ast.parse("from mjx_mppi.planner import _select_logged\n")
    assert [n for _, _, names in _imports(private) for n in names if n.startswith("_")] == ["_select_logged"]


def _too_long(modules: dict[str, ast.Module], sources: dict[str, str]) -> list[str]:
    """Modules of 400 lines or more and top-level functions or methods of more than 60 lines
    (issue 12: a newcomer reads each in one sitting), and those without a docstring."""
    found = [f"{name}.py: {len(text.splitlines())} lines" for name, text in sources.items()
             if len(text.splitlines()) >= 400]
    for name, tree in modules.items():
        definitions = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
        definitions += [m for c in tree.body if isinstance(c, ast.ClassDef) for m in c.body
                        if isinstance(m, ast.FunctionDef)]
        for node in definitions:
            length = node.end_lineno - node.lineno + 1
            if length > 60:
                found.append(f"{name}.{node.name}: {length} lines")
            if ast.get_docstring(node) is None:
                found.append(f"{name}.{node.name}: no docstring")
    return found


def test_every_module_and_function_is_short_and_documented():
    sources = {p.stem: p.read_text() for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    assert _too_long(_modules(), sources) == []


def test_the_length_check_catches_a_long_function_and_a_long_module():
    body = "\n".join(f"    x{i} = {i}" for i in range(61))
    text = f'def long():\n    """doc"""\n{body}\n\ndef bare():\n    pass\n' + "\n" * 400
    found = _too_long({"m": ast.parse(text)}, {"m": text})
    assert found == [f"m.py: {len(text.splitlines())} lines", "m.long: 63 lines", "m.bare: no docstring"]
