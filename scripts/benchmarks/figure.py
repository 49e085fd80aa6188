"""The log-log scaling figure (matplotlib, imported only when a figure is drawn)."""

from __future__ import annotations

from pathlib import Path


def plot_run(ax_n, ax_t, results: dict) -> None:
    """One run's lines: iteration and rollout time against N (left), iteration time against T
    for each N of the scaling section (right), in milliseconds."""
    scaling = results.get("scaling") or {}
    device = results["machine"]["device"]
    rows = [r for r in scaling.get("by_N", []) if "median_s" in r]
    if rows:
        ax_n.loglog(
            [r["N"] for r in rows],
            [r["median_s"] * 1e3 for r in rows],
            "o-",
            label=f"iteration, {device}",
        )
    rollouts = results.get("rollouts", {}).get("dubins_car", {})
    for key, style, name in (("mjx", "s:", "MJX rollout"), ("floor", "x--", "JAX floor rollout")):
        pts = [r for r in rollouts.get(key, []) if "median_s" in r]
        if pts:
            ax_n.loglog(
                [r["N"] for r in pts],
                [r["median_s"] * 1e3 for r in pts],
                style,
                label=f"{name}, {device}",
            )
    for n in sorted({r["N"] for r in scaling.get("by_T", [])}):
        pts = [r for r in scaling["by_T"] if r["N"] == n and "median_s" in r]
        ax_t.loglog(
            [r["horizon"] for r in pts],
            [r["median_s"] * 1e3 for r in pts],
            "o-",
            label=f"N = {n}, {device}",
        )


def plot_scaling(results_list: list[dict], path: Path) -> None:
    """Log-log iteration time against N and against T, one line per run, written as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_n, ax_t) = plt.subplots(1, 2, figsize=(11, 5.4))
    for results in results_list:
        plot_run(ax_n, ax_t, results)
    for ax, xlabel, title in ((ax_n, "samples N", "Dubins, T = 20"), (ax_t, "horizon T", "Dubins")):
        ax.set_xlabel(xlabel)
        ax.set_ylabel("time per call (ms)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
