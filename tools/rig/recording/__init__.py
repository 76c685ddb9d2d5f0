"""See, record and replay a run (MCAP files, Foxglove live view), on the rig's host.

    record.py    every MQTT message under the prefix into MCAP (+ derived channels)
    tap.py       the controller's hook, light: ControllerTap and RunRecording (`--record`,
                 `--foxglove` of the controller and ./demo), the recorder in its own process
    child.py     that process (python -m tools.rig.recording.child, started by tap.py)
    channels.py  the schemas of the topics and of the derived channels (stdlib only)
    derived.py   the derived channels (FK pose, attitudes, Foxglove FrameTransforms and
                 SceneUpdate; numpy, foxglove-sdk)
    sinks.py     an MCAP file and foxglove-sdk's WebSocket server (the live view)
    live.py      the same channels live, without a file
    replay.py    a recorded run fed into the controller core offline
    plot.py      a PNG from a recording
    layout.py    the saved Foxglove layout (stewart-layout.json)
Each command runs with `python -m tools.rig.recording.<name>` and has main(argv).
"""
