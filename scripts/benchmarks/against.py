"""``--against REF``: the same benchmark run on another commit, beside this tree's, in one run.

The commit is exported (``git archive``) into a temporary folder and ``scripts/bench.py`` runs
there, in a child process that imports that tree's ``mjx_mppi`` (``PYTHONPATH``: the tree
first; the interpreter and its packages are this one's), with this run's options less the
outputs and ``--against``. Its results are kept under ``results["against"]``; the
``comparison`` table pairs every timed figure (a ``median_s`` or ``ms_per_step``) that both runs
measured at the same place in their results, with the ratio this / REF. The two runs follow each
other on one machine, so a drift of a shared machine between them shows as a ratio too: run the
comparison twice, or in both orders, before reading a few percent into it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
TIMED = ("median_s", "ms_per_step")
"""The keys of a result that are a time per call (seconds or milliseconds)."""


# This run's options the child does not get: the outputs and --against, each with one value.
_LEFT_OUT = {"--against": 1, "--json": 1, "--markdown": 1, "--label": 1, "--plot": 1}


def child_argv(argv: list[str], json_path: Path) -> list[str]:
    """This run's options for the child: outputs and ``--against`` left out, ``--json`` set."""
    from mjx_mppi.cli._reproduce import without_options

    return [*without_options(argv, _LEFT_OUT), "--json", str(json_path), "--quiet"]


def run_against(ref: str, argv: list[str], log) -> dict[str, Any]:
    """Run the benchmark of ``argv`` on commit ``ref``; its results, or the reason it failed."""
    try:
        commit = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--verify", f"{ref}^{{commit}}"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except subprocess.CalledProcessError as exc:
        return {"ref": ref, "error": f"not a commit of {REPO}: {exc.stderr.strip()}"}
    with tempfile.TemporaryDirectory(prefix="bench-against-") as folder:
        tree = Path(folder) / "tree"
        tree.mkdir()
        archive = Path(folder) / "tree.tar"
        with open(archive, "wb") as handle:
            subprocess.run(["git", "-C", str(REPO), "archive", commit], stdout=handle, check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(tree, filter="data")
        out = Path(folder) / "against.json"
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")]),
        }
        log(f"[against {ref} = {commit[:10]}] scripts/bench.py in {tree}")
        proc = subprocess.run(
            [sys.executable, str(tree / "scripts" / "bench.py"), *child_argv(argv, out)],
            cwd=tree,
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode or not out.is_file():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            return {"ref": ref, "commit": commit, "error": " | ".join(tail)}
        return {"ref": ref, "commit": commit, "results": json.loads(out.read_text())}


def _timed(node: Any, path: tuple = ()) -> Iterator[tuple[tuple, str, float]]:
    """(path, key, value) of every timed figure in a results tree."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key in TIMED and isinstance(value, (int, float)):
                yield path, key, float(value)
            elif key not in ("against", "config", "machine", "targets"):
                yield from _timed(value, (*path, _label(key, value)))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _timed(value, (*path, _label(i, value)))


def _label(key: Any, value: Any) -> str:
    """A row's name in a path: what names a list item (its N, lever, label), else its index."""
    if isinstance(value, dict):
        for name in ("label", "lever", "method", "variant", "N"):
            if name in value and not isinstance(value[name], (dict, list)):
                return f"{name}={value[name]}" if name == "N" else str(value[name])
    return str(key)


def comparison(results: dict) -> list[dict[str, Any]]:
    """Every timed figure both runs measured: path, this tree's value, REF's, this / REF."""
    against = results.get("against", {}).get("results")
    if not against:
        return []
    theirs = {(path, key): value for path, key, value in _timed(against)}
    rows = []
    for path, key, value in _timed(results):
        other = theirs.get((path, key))
        if other is not None and other > 0:
            rows.append(
                {
                    "what": " / ".join(path),
                    "key": key,
                    "this": value,
                    "ref": other,
                    "ratio": value / other,
                }
            )
    return rows


def comparison_table(results: dict) -> list[str]:
    """The markdown table of ``comparison`` (nothing when no ``--against`` run was made)."""
    against = results.get("against")
    if not against:
        return []
    head = (
        f"**This tree against {against['ref']}** ({against.get('commit', '?')[:10]}, same "
        "machine, one after the other)"
    )
    if "error" in against:
        return [head, "", f"The run on {against['ref']} failed: {against['error']}", ""]
    rows = comparison(results)
    lines = [
        head,
        "",
        "| figure | this tree | " + against["ref"] + " | this / ref |",
        "|---|---:|---:|---:|",
    ]
    for row in rows:
        scale = 1e3 if row["key"] == "median_s" else 1.0  # seconds or already milliseconds
        lines.append(
            f"| {row['what']} | {scale * row['this']:.3f} ms | {scale * row['ref']:.3f} ms | "
            f"{row['ratio']:.2f} |"
        )
    if not rows:
        lines.append("| (no timed figure in both runs) | | | |")
    return lines + [""]
