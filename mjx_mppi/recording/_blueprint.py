"""The default layout of a `Recorder`'s recording in the Rerun viewer (its blueprint).

A 3D view of the scene, the goals, the sampled and planned paths, beside one time-series plot
per diagnostic (and per declared MPC metric), with tabs of the weight histogram, the sorted
weights, the mean controls and the events below; the time panel starts on ``mpc_step`` when
MPC metrics are declared, else on ``iteration``.
"""

from __future__ import annotations

import rerun.blueprint as rrb

SCALAR_FIELDS = (
    "free_energy",
    "mean_cost",
    "best_sample_cost",
    "grad_norm",
    "ess",
    "acceptance",
    "step_size",
    "status",
)
"""The `Diagnostics` fields logged as ``diagnostics/<field>`` scalars, in plot order."""


def default_blueprint(mpc_metrics: tuple[str, ...]) -> rrb.Blueprint:
    """3D scene beside the diagnostic plots, weights and events in tabs below the plots."""
    scene = rrb.Spatial3DView(
        name="scene",
        origin="/",
        contents=[
            "scene/**",
            "goal/**",
            "plan/samples/**",
            "plan/mean",
            "plan/site/**",
            "plan/body/**",
            "plan/chosen/**",
            "mpc/executed/**",
            "mpc/plan/**",
        ],
    )
    # One plot per quantity (their scales differ by orders of magnitude); the view title names
    # it, so the legend would only hide the curve.
    no_legend = rrb.PlotLegend(visible=False)
    plots = [
        rrb.TimeSeriesView(name=name, origin=f"diagnostics/{name}", plot_legend=no_legend)
        for name in SCALAR_FIELDS
    ]
    plots += [
        rrb.TimeSeriesView(name=f"mpc {name}", origin=f"mpc/metrics/{name}", plot_legend=no_legend)
        for name in mpc_metrics
    ]
    details = rrb.Tabs(
        rrb.BarChartView(
            name="weight histogram, log10(N w)", origin="weights/histogram", plot_legend=no_legend
        ),
        rrb.BarChartView(name="sorted weights", origin="weights/sorted", plot_legend=no_legend),
        rrb.BarChartView(name="mean controls", origin="plan/controls"),
        rrb.TextLogView(name="events", origin="diagnostics/events"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            scene,
            rrb.Vertical(rrb.Grid(*plots, grid_columns=2), details, row_shares=[3, 2]),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="mpc_step" if mpc_metrics else "iteration"),
    )
