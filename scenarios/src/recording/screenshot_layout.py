"""The handover's layout (scenarios/src/recording/sdk.rs `blueprint`) for a headless
screenshot: side panels and the time panel collapsed, the time cursor following the end of
the recording (record up to the moment to show with --duration)."""
import sys
import rerun.blueprint as rrb

views = sys.argv[2:] or ["youbot_a", "youbot_b"]
out = sys.argv[1]
plots = [rrb.TimeSeriesView(name=f"{v}: position errors (m)", origin=f"errors/{v}") for v in views]
if views != ["none"]:
    plots.append(rrb.TimeSeriesView(name="odometry drift (m)", origin="drift"))
else:
    plots = []
top = rrb.Horizontal(
    rrb.Spatial3DView(name="world", origin="world"),
    rrb.Vertical(
        rrb.GraphView(name="logical model", origin="model/graph"),
        rrb.TextLogView(name="topology changes", origin="log/topology"),
        row_shares=[3.0, 1.0],
    ),
    column_shares=[3.0, 1.2],
)
root = rrb.Vertical(top, rrb.Horizontal(*plots), row_shares=[3.0, 1.2]) if plots else top
bp = rrb.Blueprint(
    root,
    rrb.BlueprintPanel(state="collapsed"),
    rrb.SelectionPanel(state="collapsed"),
    rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"),
    auto_views=False,
)
bp.save("consistent_world_models", out)
