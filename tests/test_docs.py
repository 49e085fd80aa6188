"""Every code block of the README and docs/ is checked: TOML parsed and loaded as a task (a
fragment merged into the bundled task named by a ``<!-- task: NAME -->`` line above it), MJCF
compiled by C MuJoCo, each ``mjx-mppi`` command parsed by the command's own parser and each
script it names present; the Python blocks run, at tiny sizes, in the end-to-end tier."""

import re
import shlex
import tomllib
from pathlib import Path

import mujoco
import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", REPO / "CHANGELOG.md", *sorted((REPO / "docs").rglob("*.md"))]
FENCE = re.compile(
    r"^(?:<!-- task: (?P<task>\w+) -->\n)?```(?P<lang>\w+)\n(?P<code>.*?)^```$", re.M | re.S
)


def blocks(lang):
    """(page, index, code, task) of every ``lang`` block of every page."""
    found = []
    for page in PAGES:
        text = page.read_text()
        for i, m in enumerate(m for m in FENCE.finditer(text) if m["lang"] == lang):
            found.append(
                pytest.param(page, m["code"], m["task"], id=f"{page.relative_to(REPO)}-{lang}{i}")
            )
    return found


def test_the_fence_pattern_finds_the_blocks_of_a_page():
    text = "x\n```toml\na = 1\n```\n<!-- task: pusher -->\n```toml\nb = 2\n```\n```bash\nls\n```\n"
    found = [(m["lang"], m["code"], m["task"]) for m in FENCE.finditer(text)]
    assert found == [
        ("toml", "a = 1\n", None),
        ("toml", "b = 2\n", "pusher"),
        ("bash", "ls\n", None),
    ]


def _merge(base: dict, fragment: dict) -> dict:
    merged = dict(base)
    for key, value in fragment.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            merged[key] = _merge(base[key], value)
        else:
            merged[key] = value
    return merged


def _mjcf_blocks(page: Path) -> dict:
    """{model name: MJCF} of the page's xml blocks."""
    return {
        re.search(r'<mujoco model="(\w+)"', m["code"])[1]: m["code"]
        for m in FENCE.finditer(page.read_text())
        if m["lang"] == "xml"
    }


@pytest.mark.parametrize("page, code, task", blocks("toml"))
def test_a_toml_block_is_a_task_that_loads(page, code, task, tmp_path, monkeypatch):
    from mjx_mppi import load_settings, load_task
    from mjx_mppi._settings import Settings
    from mjx_mppi.tasks import _file

    raw = tomllib.loads(code)
    if task is None:
        assert "model" in raw, "a fragment needs a <!-- task: NAME --> line above its fence"
        model = raw["model"]
        stem = Path(model).stem
        xml = _mjcf_blocks(page).get(stem)
        source = (REPO / "models" / model).read_text() if xml is None else xml
        (tmp_path / model).write_text(source)
        path = tmp_path / f"{stem}.toml"
        path.write_text(code)
    else:
        path, base = _file.read_task_file(task)
        merged = _merge(base, raw)
        reader = lambda name: (path, merged)  # noqa: E731
        monkeypatch.setattr(_file, "read_task_file", reader)
        monkeypatch.setattr("mjx_mppi._settings.read_task_file", reader)
    loaded = load_task(path)
    assert loaded.horizon >= 1
    assert isinstance(load_settings(path), Settings)


@pytest.mark.parametrize("page, code, task", blocks("xml"))
def test_an_xml_block_compiles_in_c_mujoco(page, code, task):
    model = mujoco.MjModel.from_xml_string(code)
    assert model.nu >= 1


def _commands(code: str):
    """Each command of a bash block: continuation lines joined, comments dropped, split at
    ``&&``; the leading ``.venv/bin/`` dropped."""
    joined = code.replace("\\\n", " ")
    for line in joined.splitlines():
        words = shlex.split(line, comments=True)
        command = []
        for word in [*words, "&&"]:
            if word in ("&&", "&"):
                if command:
                    command[0] = command[0].removeprefix(".venv/bin/")
                    yield command
                command = []
            else:
                command.append(word)


@pytest.mark.parametrize("page, code, task", blocks("bash"))
def test_a_bash_block_names_options_and_scripts_that_exist(page, code, task):
    from mjx_mppi.cli._parser import build_parser

    parser = build_parser()
    for command in _commands(code):
        if command[0] == "mjx-mppi":
            try:
                parser.parse_args(command[1:])
            except SystemExit:
                pytest.fail(f"{page.name}: `{shlex.join(command)}` does not parse")
        scripts = [w for w in command if w.startswith("scripts/")]
        for script in scripts:
            assert (REPO / script).exists(), f"{page.name}: {script} does not exist"


def test_the_bash_check_catches_an_unknown_option():
    from mjx_mppi.cli._parser import build_parser

    (command,) = _commands("mjx-mppi plan dubins_car --no-such-option  # x\n")
    with pytest.raises(SystemExit):
        build_parser().parse_args(command[1:])


TINY = [
    (r'load_settings\("(\w+)"\)', r'load_settings("\1", num_samples=16, iterations=2)'),
    (r"num_samples=\d+", "num_samples=16"),
    (r"iterations=\d+", "iterations=2"),
    (r"max_steps=\d+", "max_steps=2"),
    (r"range\(\d+\)", "range(2)"),
]


def tiny(code: str) -> str:
    """The block with its sample counts, iterations and loop lengths made small."""
    for pattern, replacement in TINY:
        code = re.sub(pattern, replacement, code)
    return code


def test_tiny_sizes_replace_what_sets_the_cost_of_a_run():
    code = "SamplingConfig(num_samples=1024, iterations=500)\nfor _ in range(30): pass"
    assert tiny(code) == "SamplingConfig(num_samples=16, iterations=2)\nfor _ in range(2): pass"
    assert tiny('load_settings("dubins_car")') == (
        'load_settings("dubins_car", num_samples=16, iterations=2)'
    )


@pytest.mark.e2e
@pytest.mark.parametrize(
    "page", [p for p in PAGES if any(m["lang"] == "python" for m in FENCE.finditer(p.read_text()))]
)
def test_the_python_blocks_of_a_page_run_at_tiny_sizes(page, monkeypatch):
    """The page's blocks in order, in one namespace, from the repository root; a block that
    builds a planner without sizes gets the library's defaults."""
    monkeypatch.chdir(REPO)
    namespace = {"__name__": "docs_example"}
    for m in FENCE.finditer(page.read_text()):
        if m["lang"] == "python":
            exec(compile(tiny(m["code"]), f"{page.name}:python", "exec"), namespace)


def test_the_api_reference_lists_every_public_name():
    """docs/api.md has one ``::: module.Name`` entry for each name of ``__all__`` of mjx_mppi
    and its subpackages, each entry in the module the name resolves from (so the page follows
    the code)."""
    import importlib

    entries = re.findall(r"^::: ([\w.]+)$", (REPO / "docs" / "api.md").read_text(), re.M)
    listed = {entry.rsplit(".", 1)[1]: entry.rsplit(".", 1)[0] for entry in entries}
    assert len(listed) == len(entries), "a name is listed twice"
    expected = {}
    for package in ("", ".tasks", ".sim", ".core", ".mpc", ".recording", ".baselines"):
        module = importlib.import_module(f"mjx_mppi{package}")
        for name in getattr(module, "__all__", []):
            expected[name] = getattr(module, name)
    assert set(listed) == set(expected)
    for name, module in listed.items():
        assert getattr(importlib.import_module(module), name) is expected[name], name
