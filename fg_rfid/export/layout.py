"""The Foxglove layout of ``docs/foxglove-layout.json``, built with ``foxglove-sdk``'s layout types.

A 3-D panel with the antennas, the track, the 1-sigma ellipses and (handheld) the user's
poses, beside two plots: the distance to the truth, and the estimate's coordinates against
the truth's (where the recording has a truth in the estimate's frame). Regenerate the file with
``python -m fg_rfid.export.layout docs/foxglove-layout.json``.
"""

from __future__ import annotations

import json
import sys

from fg_rfid.export.foxglove import ANTENNAS, ERROR, TAG, TRACK, UNCERTAINTY, USER


def foxglove_layout() -> str:
    """The layout as Foxglove imports it (*Layouts*, *Import from file*): JSON text."""
    import foxglove.layouts as fl

    orange, blue, green = "#ff8c1a", "#3373f2", "#4dcc59"
    scene = fl.ThreeDeePanel(
        title="tag, track, 1-sigma ellipses, antennas",
        config=fl.ThreeDeeConfig(
            topics={
                TAG: fl.BaseRendererPoseTopicSettings(visible=True, type="arrow", color=orange),
                TRACK: fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.02),
                UNCERTAINTY: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                ANTENNAS: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                USER: fl.BaseRendererPoseTopicSettings(visible=True, type="arrow", color=green),
            },
        ),
    )
    error = fl.PlotPanel(
        title="distance to the truth (m)",
        config=fl.PlotConfig(paths=[fl.PlotSeries(value=f"{ERROR}.error_m", label="error (m)", color=orange)]),
    )
    coordinates = fl.PlotPanel(
        title="estimate and truth (m)",
        config=fl.PlotConfig(paths=[
            fl.PlotSeries(value=f"{TAG}.pose.position.x", label="x", color=orange),
            fl.PlotSeries(value=f"{ERROR}.truth_x", label="true x", color=orange, line_style="dashed"),
            fl.PlotSeries(value=f"{TAG}.pose.position.y", label="y", color=blue),
            fl.PlotSeries(value=f"{ERROR}.truth_y", label="true y", color=blue, line_style="dashed"),
        ]),
    )
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=scene),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=1, content=error),
            fl.SplitItem(proportion=1, content=coordinates),
        ])),
    ]))
    return json.dumps(json.loads(layout.to_json()), indent=1) + "\n"


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m fg_rfid.export.layout OUT.json")
    with open(sys.argv[1], "w", encoding="utf-8") as out:
        out.write(foxglove_layout())
