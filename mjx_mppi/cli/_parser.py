"""The ``mjx-mppi`` argument parser: every option with its default stated in ``--help``.

Building it imports no JAX: the choices and the defaults of the sampling and execution options
are read from ``mjx_mppi.core._config``, and the algorithms' defaults (their classes import
JAX) only when ``--help`` is formatted (``_HelpFormatter``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from mjx_mppi.core._config import (
    FAMILIES,
    PLAN_CHOICES,
    SPLINES,
    STEP_SIZE_POLICIES,
    ExecutionConfig,
    SamplingConfig,
)
from mjx_mppi.core.algorithms._registry import algorithm_class, algorithm_names
from mjx_mppi.mpc._config import ON_INFEASIBLE, MpcConfig
from mjx_mppi.tasks._backend import BACKENDS

RULE_DEFAULT = (
    "{rule default}"  # in a help text: the default of the first algorithm with that option
)


class _HelpFormatter(argparse.HelpFormatter):
    """Fills ``RULE_DEFAULT`` with the default of the option (``action.dest``) in the first
    algorithm of the registry that has it, when the help is printed."""

    def _get_help_string(self, action):
        text = super()._get_help_string(action)
        if text and RULE_DEFAULT in text:
            for name in algorithm_names():
                fields = {f.name: f.default for f in dataclasses.fields(algorithm_class(name))}
                if action.dest in fields:
                    return text.replace(RULE_DEFAULT, str(fields[action.dest]))
        return text


def _defaults(*config_classes) -> dict:
    """Each field of the config dataclasses and its default."""
    return {f.name: f.default for cls in config_classes for f in dataclasses.fields(cls)}


def _default(name: str, section: str = "planner") -> str:
    """``(default: the task file's [section] NAME, else D)``, D the configs' default or the
    algorithm's (filled in by ``_HelpFormatter``)."""
    d = _defaults(SamplingConfig, ExecutionConfig, MpcConfig)
    return f"(default: the task file's [{section}] {name}, else {d.get(name, RULE_DEFAULT)})"


def _planner_options(parser: argparse.ArgumentParser) -> None:
    """The planner options of ``plan`` and ``mpc``."""
    default = _default

    g = parser.add_argument_group("planner")
    g.add_argument(
        "--samples",
        type=int,
        dest="num_samples",
        metavar="N",
        help=f"samples per iteration {default('num_samples')}",
    )
    g.add_argument(
        "--iterations",
        type=int,
        metavar="K",
        help=f"most inner iterations per plan {default('iterations')}",
    )
    g.add_argument(
        "--temperature",
        type=float,
        metavar="TAU",
        help=f"temperature tau > 0 {default('temperature')}",
    )
    g.add_argument(
        "--sigma", type=float, help=f"sampling standard deviation > 0 {default('sigma')}"
    )
    g.add_argument(
        "--step-size",
        choices=STEP_SIZE_POLICIES,
        dest="step_size",
        help="step-size policy: mppi (eta=1), fixed (--eta), lipschitz (1/L_Sigma), diameter "
        f"(Theorem 2 bound), adaptive (1/L_hat each iteration) {default('step_size')}",
    )
    g.add_argument("--eta", type=float, help=f"step size for --step-size fixed {default('eta')}")
    g.add_argument(
        "--tolerance",
        type=float,
        metavar="TOL",
        help=f"stop when ||grad F||_P <= TOL, 0 never stops early {default('tolerance')}",
    )
    g.add_argument("--seed", type=int, help=f"PRNG seed {default('seed')}")
    g.add_argument(
        "--plan-choice",
        choices=PLAN_CHOICES,
        dest="plan_choice",
        help="the plan applied and reported: mean (the family's mean, Algorithm 1) or best (the "
        "cheaper of the "
        "mean and the best feasible sample seen: an ablation beyond the paper) "
        f"{default('plan_choice')}",
    )
    g.add_argument(
        "--deadline-ms",
        type=float,
        dest="deadline_ms",
        metavar="MS",
        help="time budget of an MPC step in milliseconds: each step runs as many of the K "
        "iterations as the earlier steps' times say fit (C MuJoCo plant) "
        f"{default('deadline_ms')}",
    )
    g.add_argument(
        "--family",
        choices=FAMILIES,
        help="sampling family: gaussian (the paper's fixed covariance sigma^2 I) or log-mppi "
        "(Log-MPPI's normal "
        f"log-normal noise of the same variance, heavier tails) {default('family')}",
    )
    g.add_argument(
        "--no-antithetic",
        dest="antithetic",
        action="store_const",
        const=False,
        help="plain instead of antithetic (mu +- eps) sampling (default: antithetic)",
    )
    g.add_argument(
        "--backend",
        choices=("auto", *BACKENDS),
        help="the MJX implementation the rollouts and the MJX plant step with: auto (MuJoCo "
        "Warp on a GPU where contacts or constraints can occur and warp-lang is installed, "
        "else MJX's JAX step; the summary says which and why), jax (MJX's JAX step) or warp "
        f"(MuJoCo Warp; needs warp-lang, the mjx-mppi[warp] extra) {default('backend')}",
    )
    g.add_argument(
        "--shard-samples",
        dest="shard_samples",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="split the samples across all visible devices (JAX NamedSharding); N must divide "
        "evenly "
        "(default: on when JAX runs on a CPU with several cores, where mjx-mppi makes one XLA "
        "device per "
        "core (see MJX_MPPI_CPU_DEVICES) and N divides evenly, with --backend jax or auto; off "
        "elsewhere)",
    )


def _algorithm_options(parser: argparse.ArgumentParser) -> None:
    """The update rule and its own options, for ``plan`` and ``mpc`` (docs/algorithms.md)."""
    default = _default

    g = parser.add_argument_group("update rule")
    g.add_argument(
        "--algorithm",
        choices=algorithm_names(),
        help="mppi (the paper's preconditioned step, fixed sigma), cov-adapt (sigma learned too: "
        "natural-gradient step "
        "on (mu, log sigma)), cem (refit mean and variance to the elites) or predictive (the mean "
        "jumps to the "
        "cheapest feasible candidate) (default: the task file's [planner] algorithm, else mppi)",
    )
    g.add_argument(
        "--elite-fraction",
        type=float,
        dest="elite_fraction",
        metavar="F",
        help=f"cem: fraction of the samples refit to, in (0, 1] {default('elite_fraction')}",
    )
    g.add_argument(
        "--smoothing",
        type=float,
        metavar="A",
        help=f"cem: theta <- (1 - A) theta + A refit, A in (0, 1] {default('smoothing')}",
    )
    g.add_argument(
        "--sigma-min",
        type=float,
        dest="sigma_min",
        help="cov-adapt, cem: smallest sigma (default: the task file's, else 0.1 x --sigma)",
    )
    g.add_argument(
        "--sigma-max",
        type=float,
        dest="sigma_max",
        help="cov-adapt, cem: largest sigma (default: the task file's, else 10 x --sigma)",
    )


def _task_options(parser: argparse.ArgumentParser) -> None:
    """Options that rebuild the task or set its nominal controls, for ``plan`` and ``mpc``."""
    g = parser.add_argument_group("task")
    g.add_argument(
        "--horizon",
        type=int,
        metavar="T",
        help="horizon T in control steps (default: the task file's horizon)",
    )

    g.add_argument(
        "--controls",
        choices=("reject", "clip"),
        dest="control_bounds",
        help="a sample outside the actuators' ctrlrange: reject (infeasible, weight 0, as in the "
        "paper) or clip "
        "(applied clipped) (default: the task file's [bounds] controls, else reject)",
    )
    g.add_argument(
        "--initial-ctrl",
        dest="initial_ctrl",
        metavar="U1,U2,...",
        help="nominal controls, one per decision actuator, held over the horizon: the first mean "
        "(warm starts "
        "follow in mpc) (default: the task file's [start] ctrl, else zeros moved into the "
        "ctrlrange)",
    )


def _control_options(parser: argparse.ArgumentParser) -> None:
    """The decision parametrisation (``mjx_mppi.core._splines``) and the control period."""
    g = parser.add_argument_group("controls")
    g.add_argument(
        "--knots",
        type=int,
        metavar="K",
        help="spline knots: the decision steps, the controls u = B k "
        "interpolated from them (default: the task file's [controls] knots, else one per control "
        "step)",
    )
    g.add_argument(
        "--spline",
        choices=SPLINES,
        help="the knots' interpolant: zero (zero-order hold), linear or cubic "
        "(Catmull-Rom; overshoots between knots) (default: the task file's [controls] spline, else "
        f"{_defaults(SamplingConfig)['spline']})",
    )
    g.add_argument(
        "--control-period",
        type=int,
        dest="control_period",
        metavar="P",
        help="simulation steps each control is held for (default: the task file's [controls] "
        "period, else 1)",
    )


def _mpc_options(parser: argparse.ArgumentParser) -> None:
    """The closed-loop options of ``mpc``."""

    def default(name: str) -> str:
        return _default(name, "mpc")

    g = parser.add_argument_group("closed loop")
    g.add_argument(
        "--max-steps", type=int, metavar="S", help=f"most MPC steps {default('max_steps')}"
    )
    g.add_argument(
        "--goal-tolerance",
        type=float,
        metavar="D",
        help="goal reached when the goal coordinates are within D of the target "
        f"{default('goal_tolerance')}",
    )
    g.add_argument(
        "--on-infeasible",
        choices=ON_INFEASIBLE,
        help="where a step's plan is infeasible: apply the best feasible candidate of the step "
        "(best_feasible), end the episode (stop), or apply the plan anyway (mean) "
        f"{default('on_infeasible')}",
    )
    g.add_argument(
        "--hold-steps",
        type=int,
        metavar="H",
        help="success needs the goal test to hold for H consecutive MPC steps "
        f"{default('hold_steps')}",
    )
    g.add_argument(
        "--stop-at-goal",
        action=argparse.BooleanOptionalAction,
        help="end the episode once the goal is reached (and held); --no-stop-at-goal runs every "
        f"step {default('stop_at_goal')}",
    )
    g.add_argument(
        "--realtime",
        action=argparse.BooleanOptionalAction,
        help="run the episode in wall-clock time: the planner replans continuously in a thread "
        "on the newest plant state while C MuJoCo, paced to the clock, reads the newest plan at "
        "every physics step; reports the replanning rate and the delay from a state to its plan "
        f"{default('realtime')}",
    )
    g.add_argument(
        "--compensate-delay",
        action=argparse.BooleanOptionalAction,
        help="with --realtime, plan from the state predicted for the time the plan takes effect "
        f"(--no-compensate-delay: from the measured state) {default('compensate_delay')}",
    )
    g.add_argument(
        "--plant",
        choices=("mujoco", "mjx"),
        help="the system controlled: C MuJoCo on the same MJCF, or MJX (the whole episode is then "
        "one "
        "compiled program, and recordings hold the MPC steps but not the per-iteration samples) "
        f"{default('plant')}",
    )


def _output_options(parser: argparse.ArgumentParser) -> None:
    """Recording, JSON and progress options."""
    g = parser.add_argument_group("output")
    g.add_argument(
        "--record",
        metavar="PATH",
        help="write a Rerun recording (.rrd) here as the run goes (default: none)",
    )
    g.add_argument(
        "--connect",
        nargs="?",
        const="rerun+http://127.0.0.1:9876/proxy",
        metavar="URL",
        help="stream the recording live to a running Rerun viewer (start one with `rerun`), "
        "alongside or instead of "
        "the .rrd file; URL as `rerun --connect` takes it, or a port (default: no stream; without "
        "URL: "
        "rerun+http://127.0.0.1:9876/proxy)",
    )
    g.add_argument(
        "--record-every",
        type=int,
        default=1,
        metavar="N",
        help="record the paths, weights and poses of every N-th iteration and MPC step only; the "
        "diagnostics and "
        "metrics of all (default: 1, everything)",
    )
    g.add_argument(
        "--max-logged-samples",
        type=int,
        default=64,
        metavar="M",
        help="sampled trajectories logged per iteration: the top-weighted half plus a random "
        "subset (default: 64)",
    )
    g.add_argument("--json", metavar="PATH", help="write the summary as JSON here (default: none)")
    g.add_argument(
        "--force",
        action="store_true",
        help="let --record and --json replace an existing file that is not a recording or a "
        "summary of mjx-mppi (never an input of the run, each other, a directory, a FIFO or a "
        "device) (default: refuse)",
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar (default: show it)")


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr (status 2) naming the fault and
    where the options are listed, as every other refusal of the command is; an option given
    before the command (``mjx-mppi --bogus``) is named, not reported as a missing command."""

    _command = ""

    def error(self, message: str):
        # The top-level parser reports a subcommand's unknown options: point at its help.
        where = f"{self.prog} {self._command}" if self._command else self.prog
        self.exit(2, f"{self.prog}: error: {message}; see `{where} --help`\n")

    def parse_args(self, args=None, namespace=None):
        args = list(sys.argv[1:] if args is None else args)
        first = (args or [""])[0]
        self._command = first if first in ("plan", "mpc", "tasks", "rerun") else ""
        if self.prog == "mjx-mppi" and first.startswith("-") and first not in ("-h", "--help"):
            self.error(
                f"unrecognized option {first}: options go after the command "
                f"(mjx-mppi plan TASK {first} ...); commands are plan, mpc, tasks and rerun"
            )
        return super().parse_args(args, namespace)


def build_parser() -> argparse.ArgumentParser:
    """The ``mjx-mppi`` parser: ``plan``, ``mpc`` and ``tasks``."""
    parser = _Parser(
        prog="mjx-mppi",
        formatter_class=_HelpFormatter,
        description="Sampling-based trajectory planning on MuJoCo scenes: MPPI as preconditioned "
        "gradient descent on the free energy, rolled out with MJX.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    plan = sub.add_parser(
        "plan",
        formatter_class=_HelpFormatter,
        help="optimise one open-loop control sequence",
        description="Optimise an open-loop control sequence for TASK and print a summary (with one "
        "warning line "
        "naming the cause and the option to change when under 1% of the samples are feasible).",
    )
    plan.add_argument(
        "task",
        metavar="TASK",
        help="a task file (.toml) or a bundled task name (see `mjx-mppi tasks`)",
    )
    _planner_options(plan)
    _algorithm_options(plan)
    _control_options(plan)
    _task_options(plan)
    _output_options(plan)
    mpc = sub.add_parser(
        "mpc",
        formatter_class=_HelpFormatter,
        help="run a receding-horizon closed-loop episode",
        description="Plan with K inner iterations, apply the first control to the plant, "
        "warm-start, repeat "
        "until the goal is reached, a step limit, or no feasible plan. Under 1% of the samples "
        "feasible: one "
        "warning line names the cause and the option to change.",
    )
    mpc.add_argument(
        "task",
        metavar="TASK",
        help="a task file (.toml) or a bundled task name (see `mjx-mppi tasks`)",
    )
    _planner_options(mpc)
    _algorithm_options(mpc)
    _control_options(mpc)
    _task_options(mpc)
    _mpc_options(mpc)
    _output_options(mpc)
    sub.add_parser("tasks", help="list the bundled tasks")
    rerun = sub.add_parser(
        "rerun",
        formatter_class=_HelpFormatter,
        help="run the command of a JSON summary again",
        description="Run the plan or mpc command that wrote SUMMARY (its --json file) again: the "
        "same task file (refused if it or its MJCF changed since), the same options, these "
        "outputs. On the same stack and device the new summary equals the old one apart from the "
        "times and the output paths.",
    )
    rerun.add_argument("summary", metavar="SUMMARY", help="a JSON summary written by --json")
    rerun.add_argument("--json", metavar="PATH", help="write the new summary here")
    rerun.add_argument("--record", metavar="PATH", help="write a Rerun recording here")
    rerun.add_argument("--force", action="store_true", help="replace files that are not ours")
    rerun.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser
