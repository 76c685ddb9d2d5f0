"""See, record and replay a run (MCAP files, Foxglove live view), on the rig's host.

    record.py    every MQTT message under the prefix into MCAP (+ derived channels); the
                 controller tap and RunRecording (`--record`, `--foxglove` of the controller
                 and ./demo)
    channels.py  the schemas of the topics and the derived channels (FK pose, attitudes,
                 Foxglove FrameTransforms and SceneUpdate)
    live.py      the same channels on foxglove-sdk's WebSocket server
    replay.py    a recorded run fed into the controller core offline
    plot.py      a PNG from a recording
    layout.py    the saved Foxglove layout (stewart-layout.json)
Each runs with `python -m tools.rig.recording.<name>` and has main(argv).
"""
