"""The dashboard's layout: what an operator sees at a glance (docs/dashboard.md).

Left: the status line (or the STREAM STOPPED banner), the robot in 3D with the surfaces and the
force arrows, the top view of the support polygon with CoM and ZMP. Right: time series of the
normal force (target vs measured), the hand position error, torque utilisation per joint and
rho_r per arm, motor temperatures, the safety level with its events, and the loop timing; the
event log below. Live, the plots show the last `window_s` seconds.
"""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb


def build_blueprint(*, live: bool, window_s: float = 20.0) -> rrb.Blueprint:
    """The default blueprint (`live`: scrolling plot windows of `window_s` [s])."""
    ranges = (
        rrb.VisibleTimeRange(
            "time",
            start=rr.TimeRangeBoundary.cursor_relative(seconds=-window_s),
            end=rr.TimeRangeBoundary.cursor_relative(),
        )
        if live
        else None
    )

    def plot(name: str, origin: str, legend: bool = True) -> rrb.TimeSeriesView:
        # Many series (one per joint): no legend, the tooltip names the line under the cursor.
        return rrb.TimeSeriesView(
            name=name, origin=origin, time_ranges=ranges, plot_legend=rrb.PlotLegend(corner="LeftTop", visible=legend)
        )

    scene = rrb.Spatial3DView(
        name="Robot (FK from q + IMU), surfaces, forces",
        origin="world",
        eye_controls=rrb.EyeControls3D(position=[-0.75, -1.55, 1.35], look_target=[0.2, 0.05, 0.7], eye_up=[0, 0, 1]),
        line_grid=rrb.LineGrid3D(visible=True, spacing=0.25),
    )
    top = rrb.Spatial2DView(
        name="Top view (forward up): support polygon, CoM ●yellow, ZMP ●red, hands, surfaces",
        origin="top",
        visual_bounds=rrb.VisualBounds2D(x_range=[-0.5, 0.5], y_range=[-0.6, 0.35]),
    )
    left = rrb.Vertical(
        rrb.TextDocumentView(name="Status", origin="status"),
        scene,
        top,
        row_shares=[0.09, 0.58, 0.33],
    )
    temperatures = rrb.Tabs(
        plot("Motor temperature: hottest [°C]", "plots/temperature/hottest"),
        plot("Winding per joint [°C]", "plots/temperature/winding", legend=False),
        plot("Predicted winding per joint [°C]", "plots/temperature/predicted", legend=False),
        plot("Casing per joint [°C]", "plots/temperature/casing", legend=False),
    )
    right = rrb.Grid(
        plot("Normal force: target vs measured [N]", "plots/force"),
        plot("Working-hand position error [m]", "plots/hand_error"),
        plot("Torque utilisation |τ|/τmax per joint", "plots/torque/utilisation", legend=False),
        plot("ρ_r per arm (paper eq. torque utilisation)", "plots/torque/rho"),
        temperatures,
        plot("Safety level (◆ events), derate", "plots/safety"),
        plot("Loop compute time [µs], overruns", "plots/timing"),
        rrb.TextLogView(name="Events", origin="events"),
        grid_columns=2,
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[0.42, 0.58]),
        rrb.TimePanel(timeline="time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )
