"""A headless screenshot of a saved recording at its last moment, without pop-ups.

    python3 scenarios/src/recording/screenshot.py RECORDING.rrd OUT.png RECORDING_ID \
        [--look-at X Y Z] [--eye X Y Z] [--layout handover|multilateration] [VIEW ...]

Record up to the moment to show (`--duration`), then run this. It starts a headless viewer
on the file (`rerun --headless`, software rendering works: `apt-get install
mesa-vulkan-drivers`, `pip install 'rerun-sdk==0.36.3'`) with its log messages off (they
would show as notifications), sends it over gRPC the recording's own layout
(scenarios/src/recording/sdk.rs `blueprint`) with the side panels collapsed, the time
cursor following the end of the data and the 3D camera at `--eye` looking at `--look-at`,
and asks it for the screenshot.
"""

import argparse
import os
import subprocess
import time

import rerun as rr
import rerun.blueprint as rrb
from rerun.experimental import ViewerClient

PORT = 9877
URL = f"rerun+http://127.0.0.1:{PORT}/proxy"

parser = argparse.ArgumentParser()
parser.add_argument("rrd")
parser.add_argument("out")
parser.add_argument("recording_id")
parser.add_argument("views", nargs="*", help="the world views (an error plot each)")
parser.add_argument("--look-at", nargs=3, type=float)
parser.add_argument("--eye", nargs=3, type=float)
parser.add_argument("--no-drift", action="store_true", help="no odometry drift plot")
parser.add_argument("--size", default="1600x900")
parser.add_argument("--layout", default="handover", choices=["handover", "multilateration"])
args = parser.parse_args()

plots = [
    rrb.TimeSeriesView(name=f"{v}: position errors (m)", origin=f"errors/{v}")
    for v in args.views
]
if args.views and not args.no_drift:
    plots.append(rrb.TimeSeriesView(name="odometry drift (m)", origin="drift"))
eye = None
if args.eye and args.look_at:
    eye = rrb.EyeControls3D(position=args.eye, look_target=args.look_at, eye_up=[0, 0, 1])
top = rrb.Horizontal(
    rrb.Spatial3DView(name="world", origin="world", eye_controls=eye),
    rrb.Vertical(
        rrb.GraphView(name="logical model", origin="model/graph"),
        rrb.TextLogView(name="topology changes", origin="log/topology"),
        row_shares=[3.0, 1.0],
    ),
    column_shares=[3.0, 1.2],
)
root = rrb.Vertical(top, rrb.Horizontal(*plots), row_shares=[3.0, 1.2]) if plots else top
if args.layout == "multilateration":
    # scenarios/src/multilateration/record.rs: the world, the errors and the NEES.
    root = rrb.Horizontal(
        rrb.Spatial3DView(name="world", origin="world", eye_controls=eye),
        rrb.Vertical(
            rrb.TimeSeriesView(name="errors (m, rad)", origin="errors"),
            rrb.TimeSeriesView(name="NEES of the start placement", origin="nees"),
        ),
        column_shares=[2.2, 1.0],
    )
blueprint = rrb.Blueprint(
    root,
    rrb.BlueprintPanel(state="collapsed"),
    rrb.SelectionPanel(state="collapsed"),
    rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"),
    auto_views=False,
)

env = dict(os.environ, RUST_LOG="off")
env.setdefault("WGPU_BACKEND", "vulkan")
viewer = subprocess.Popen(
    ["rerun", "--headless", "--hide-welcome-screen", "--window-size", args.size,
     "--port", str(PORT), args.rrd],
    env=env,
    stdout=subprocess.DEVNULL,
    stderr=subprocess.DEVNULL,
)
try:
    time.sleep(4)  # the file loads, the recording's own layout with it
    rec = rr.RecordingStream("consistent_world_models", recording_id=args.recording_id)
    rec.connect_grpc(URL)
    rec.send_blueprint(blueprint, make_active=True, make_default=True)
    rec.flush()
    time.sleep(4)  # a few frames rendered with the new layout
    ViewerClient.connect(URL).save_screenshot(os.path.abspath(args.out))
    time.sleep(1)
finally:
    viewer.kill()
    viewer.wait(timeout=10)
    os._exit(0)  # the gRPC client threads would keep the interpreter alive
