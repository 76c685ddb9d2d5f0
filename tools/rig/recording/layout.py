"""The saved Foxglove layout for a run (live or recorded): built with foxglove-sdk's
`foxglove.layouts` and shipped as tools/rig/recording/stewart-layout.json.

    python -m tools.rig.recording.layout [--out tools/rig/recording/stewart-layout.json]

Left: the 3D panel (fixed frame `world`, /tf and /scene: base, legs, platform moving with the
boat). Right, stacked: boat vs platform tilt (/attitude), the residual tilt, and each leg's set
point against its position (stewart/setpoints vs stewart/M<n>/P_Controller_State).
In Foxglove: Layout → Import from file → this JSON.
"""

import argparse
import json
import os
import sys

import foxglove.layouts as fl

LAYOUT_JSON = os.path.join(os.path.dirname(os.path.abspath(__file__)), "stewart-layout.json")
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")


def build(prefix="stewart"):
    def series(value, label, colour=None, style=None):
        return fl.PlotSeries(
            value=value, label=label, color=colour, line_style=style, timestamp_method="receiveTime"
        )

    three_d = fl.ThreeDeePanel(
        title="platform",
        config=fl.ThreeDeeConfig(
            fixed_frame="world",
            follow_tf="base",
            follow_mode="follow-position",
            camera_state=fl.ThreeDeeCameraState(
                distance=4.0, phi=65.0, theta_offset=30.0, target=(0.0, 0.0, 0.6), perspective=True
            ),
            topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
            layers={
                "grid": fl.BaseRendererGridLayerSettings(frame_id="world", size=4.0, divisions=8)
            },
        ),
    )
    tilt = fl.PlotPanel(
        title="boat vs platform tilt (°)",
        config=fl.PlotConfig(
            paths=[
                series("/attitude.boat.tilt", "boat", COLOURS[0]),
                series("/attitude.platform.tilt", "platform (FK of the counts)", COLOURS[3]),
                series(
                    "/truth.plat_tilt",
                    "platform (ground truth, emulated runs)",
                    "#000000",
                    "dashed",
                ),
            ]
        ),
    )
    residual = fl.PlotPanel(
        title="roll and pitch (°)",
        config=fl.PlotConfig(
            paths=[
                series("/attitude.boat.roll", "boat roll", COLOURS[0]),
                series("/attitude.boat.pitch", "boat pitch", "#17becf"),
                series("/attitude.platform.roll", "platform roll", COLOURS[3]),
                series("/attitude.platform.pitch", "platform pitch", COLOURS[1]),
            ]
        ),
    )
    legs = []
    for leg in range(1, 7):
        c = COLOURS[leg - 1]
        legs.append(
            series("%s/setpoints.set_point[%d]" % (prefix, leg - 1), "M%d set point" % leg, c)
        )
        legs.append(
            series(
                "%s/M%d/P_Controller_State.process_value" % (prefix, leg),
                "M%d position" % leg,
                c,
                "dotted",
            )
        )
    legs_panel = fl.PlotPanel(
        title="legs: set point vs position (pulses)", config=fl.PlotConfig(paths=legs)
    )
    plots = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(content=tilt),
            fl.SplitItem(content=residual),
            fl.SplitItem(content=legs_panel),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=1.2, content=three_d),
                fl.SplitItem(proportion=1, content=plots),
            ],
        )
    )


def layout_json(prefix="stewart"):
    return json.dumps(json.loads(build(prefix).to_json()), indent=1) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="python -m tools.rig.recording.layout",
        description="Write the saved Foxglove layout (JSON).",
    )
    ap.add_argument("--out", default=LAYOUT_JSON)
    ap.add_argument("--prefix", default="stewart")
    args = ap.parse_args(argv)
    with open(args.out, "w") as f:
        f.write(layout_json(args.prefix))
    print("layout: written to %s" % args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
