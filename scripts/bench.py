"""Benchmark the rollouts, the planner and the closed loop (the harness is scripts/benchmarks/).

    python scripts/bench.py --json benchmarks/results/bench_cpu.json \
        --markdown docs/BENCHMARKS.md --plot
    docs/scaling.png
    python scripts/bench.py --quick --json /tmp/bench.json      # smoke run, tiny sizes
    python scripts/bench.py --sections solver --against HEAD~1   # beside the previous commit

The floor baseline (scripts/benchmarks/jax_floor.py) is loaded from beside the harness.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchmarks.cli import main  # noqa: E402 - after the scripts folder is on sys.path

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
