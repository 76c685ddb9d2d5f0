"""The platform controller (SPEC §7): IMU attitude -> leg set points for six legs.

    .venv/bin/python -m tools.rig.controller --broker HOST:PORT [--seconds 60] ...

One concept per module:
    config.py     every configuration key with its default; the boards' legs
    sources.py    where the attitude comes from: the chip's fusion (stewart/imu) or the
                  own estimate (stewart/imu/raw, stewart/speed), both reported
    attitude.py   the own estimate (AttitudeEstimator: imufusion, the bias learned on the
                  move, the lever arm and the turn taken off; docs/ATTITUDE.md)
    law.py        the control law: reference and heading follower, prediction, clamp,
                  compensating pose, feed-forward, heave, ramp, the limiter (ControlLaw)
    states.py     the sequence's states (State)
    sequencer.py  the core (PlatformController): the sequence, the watch on the boards, the
                  stream of set points; no threads, no I/O, deterministic (publish and now
                  are injected), so tests, the emulator and recordings drive it directly
    speeds.py     the legs' speed budget from what the boards learned
    watch.py      the heartbeats: when each board's stream was last heard
    status.py     the status dict and its one-line text
    residual.py   the residual measured: the top plate's tilt from a top IMU
    correction.py the build as calibrated: the base IMU's mounting, the plate's tilt
    calibrate.py  calibrate platform / level: the procedures and the fit
    calibration_file.py  the calibration file beside the site (checked, or refused)
    calibrate_cli.py     stewart calibrate platform|level|yaw
    trim.py       the slow trim in DRIVE with a top IMU
    mount_yaw.py  the base IMU's mounting yaw estimated at sea (with a top IMU)
    link.py       the core over paho-mqtt (run_with_paho)
    cli.py        the command line (python -m tools.rig.controller)
"""

from tools.rig.controller.cli import build_parser, config_from_args, main, parse_broker, parse_lead
from tools.rig.controller.config import DEFAULT_BOARDS, DEFAULTS, boards_from
from tools.rig.controller.law import DEG, INITIAL_LEAD_S, Command, ControlLaw, predict
from tools.rig.controller.link import run_with_paho
from tools.rig.controller.sequencer import PlatformController
from tools.rig.controller.states import State
from tools.rig.controller.status import format_status

WAIT_BOARDS = State.WAIT_BOARDS
GAINS = State.GAINS
HOMING = State.HOMING
PARKING = State.PARKING
DRIVE = State.DRIVE
STOPPED = State.STOPPED
ABORTED = State.ABORTED

__all__ = [
    "ABORTED",
    "DEFAULTS",
    "DEFAULT_BOARDS",
    "DEG",
    "DRIVE",
    "GAINS",
    "HOMING",
    "INITIAL_LEAD_S",
    "PARKING",
    "STOPPED",
    "WAIT_BOARDS",
    "Command",
    "ControlLaw",
    "PlatformController",
    "State",
    "boards_from",
    "build_parser",
    "config_from_args",
    "format_status",
    "main",
    "parse_broker",
    "parse_lead",
    "predict",
    "run_with_paho",
]
