"""Resident memory of a long recorded MPC run: does the recorder grow with its file?

``mjx-mppi mpc TASK --record FILE`` for S steps (default 2000) of small N (16) and K = 1 with a
goal tolerance of 0 (every step runs), run in-process in a child per setting; the child samples
its resident set size (``/proc/self/statm``) and the file's size every 100 MPC steps and counts
the file's chunks afterwards. Settings: ``now``, the recorder as it is (flushed every
``flush_interval`` seconds, one chunk per entity and flush; the executed path in parts), and
``flush every call`` (``flush_interval=0``: about 21 chunks per MPC step, each with metadata
that Rerun's file sink keeps in memory for the footer); with ``--before DIR``, also the
recorder of another checkout (``PYTHONPATH=DIR``: the code before). Writes JSON, prints a table.

    python scripts/recording_memory.py [--steps 2000] [--samples 16] [--task double_integrator]
                                       [--settings now,"flush every call"] [--before DIR] [--out
                                       docs]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

SAMPLE_EVERY = 100
SETTINGS = {"now": None, "flush every call": 0.0}


def _rss_mb() -> float:
    """This process's resident set size in MB."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def child(args) -> dict:
    """One recorded episode in this process; the samples (step, RSS MB, file MB) and totals."""
    from rerun.chunk import RrdReader

    from mjx_mppi.cli import _main as cli
    from mjx_mppi.recording import _recorder as record

    rrd = Path(args.workdir) / "episode.rrd"
    samples = []
    log_mpc_step = record.Recorder.log_mpc_step

    def sampled(self, step, *a, **k):
        log_mpc_step(self, step, *a, **k)
        if step % SAMPLE_EVERY == 0 or step == args.steps - 1:
            samples.append((step, round(_rss_mb(), 2), round(rrd.stat().st_size / 1e6, 3)))

    record.Recorder.log_mpc_step = sampled
    if args.flush_interval is not None:
        record.Recorder.__init__ = functools.partialmethod(
            record.Recorder.__init__, flush_interval=args.flush_interval
        )
    status = cli.main(
        [
            "mpc",
            args.task,
            "--samples",
            str(args.samples),
            "--iterations",
            "1",
            "--max-steps",
            str(args.steps),
            "--goal-tolerance",
            "0",
            "--record",
            str(rrd),
            "--max-logged-samples",
            "8",
            "--quiet",
        ]
    )
    after_warmup = next(s for s in samples if s[0] >= 2 * SAMPLE_EVERY)
    return {
        "status": status,
        "samples": samples,
        "rss_after_warmup_mb": after_warmup[1],
        "rss_growth_mb": max(s[1] for s in samples if s[0] >= after_warmup[0]) - after_warmup[1],
        "file_mb": rrd.stat().st_size / 1e6,
        "chunks": sum(1 for _ in RrdReader(rrd).stream()),
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--task", default="double_integrator")
    parser.add_argument(
        "--settings", default=",".join(SETTINGS), help="comma-separated names of SETTINGS to run"
    )
    parser.add_argument(
        "--before", help="a checkout of the code before, run with the default setting as well"
    )
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--flush-interval", type=float, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--workdir", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args)))
        return {}
    from benchmarks.machine import machine_info

    result = {
        "machine": machine_info(),
        "task": args.task,
        "steps": args.steps,
        "num_samples": args.samples,
        "iterations_per_step": 1,
        "growth_measured_from_step": 2 * SAMPLE_EVERY,
        "settings": {},
    }
    runs = [(name, SETTINGS[name], None) for name in args.settings.split(",")]
    runs += [] if args.before is None else [(f"before ({args.before})", None, args.before)]
    for name, interval, code in runs:
        with tempfile.TemporaryDirectory() as workdir:
            command = [
                sys.executable,
                __file__,
                "--child",
                "--workdir",
                workdir,
                "--steps",
                str(args.steps),
                "--samples",
                str(args.samples),
                "--task",
                args.task,
            ]
            command += [] if interval is None else ["--flush-interval", str(interval)]
            env = (
                dict(os.environ)
                if code is None
                else {**os.environ, "PYTHONPATH": str(Path(code).resolve())}
            )
            done = subprocess.run(command, capture_output=True, text=True, check=True, env=env)
            result["settings"][name] = json.loads(done.stdout.strip().splitlines()[-1])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "recording_memory.json").write_text(json.dumps(result, indent=2))
    print(
        f"{args.task}, {args.steps} MPC steps, N = {args.samples}, K = 1; RSS growth from step "
        f"{2 * SAMPLE_EVERY}"
    )
    print("| recorder | RSS growth | file | chunks |\n|---|---|---|---|")
    for name, r in result["settings"].items():
        print(f"| {name} | {r['rss_growth_mb']:.1f} MB | {r['file_mb']:.1f} MB | {r['chunks']} |")
    return result


if __name__ == "__main__":
    main()
