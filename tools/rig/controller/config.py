"""The controller's configuration: every key with its default (the control law's and the
sequencer's; see law.py and sequencer.py), and the boards' legs."""

from tools.geometry import limiter as L

DEFAULT_BOARDS = (("motor1", (1, 2)), ("motor2", (3, 4)), ("motor3", (5, 6)))

DEFAULTS = {
    "prefix": "stewart",
    "boards": DEFAULT_BOARDS,  # [(node, legs)], [{"node", "legs"}] or {node: legs}
    "imu": "imu",  # the IMU board's node name
    # the attitude (sources.py, docs/ATTITUDE.md): "chip" (stewart/imu, the BNO055's fusion),
    # "own" (stewart/imu/raw through attitude.py: the IMU board in AMG mode), or "auto": own
    # when the IMU board reports AMG, else chip
    "attitude": "auto",
    "lever_arm": (0.0, 0.0, 0.0),  # m, body frame: the IMU from the boat's centre of rotation
    "estimator": {},  # attitude.DEFAULTS overrides
    # stewart/controller/attitude with every n-th raw sample (5: 20 Hz, the broker's load;
    # the estimate itself runs on every sample)
    "attitude_every": 5,
    # the top plate's IMU board (optional): its node name, publishing on <prefix>/<node>
    # (residual.py: the residual measured); None: no top IMU, the residual is not measured
    "top_imu": None,
    "residual_tau_s": 5.0,  # s: the measured tilt's mean (a low-pass)
    "residual_hz": 10.0,  # <prefix>/controller/residual
    "top_imu_silent_s": 0.5,  # the top IMU silent this long: not measured
    # the slow trim (trim.py), in DRIVE with a top IMU
    "trim": True,
    "trim_tau_s": 30.0,  # s
    "trim_rate_deg_s": 0.05,  # the fastest it moves, °/s each axis
    "trim_limit_deg": 2.0,  # the furthest, ° each axis
    "trim_disagree_deg": 3.0,  # the top IMU against the model beyond this: frozen
    # the base IMU's mounting yaw estimated at sea (mount_yaw.py), in DRIVE with a top IMU
    "mount_yaw": True,
    "mount_yaw_tau_s": 30.0,  # s: the yaw in use follows the fit
    "mount_yaw_window_s": 20.0,  # s: the fit's decaying window
    "mount_yaw_rate_deg_s": 0.1,  # the fastest it moves, °/s
    "mount_yaw_limit_deg": 5.0,  # the furthest from the calibration's yaw, °
    "rig": "",  # the rig's name (the site's): a calibration file must be this rig's
    # control law
    "reference": "level",  # "level" | "first" | "drive" (see the module docstring)
    "centre": "platform",  # "platform" | "base"
    "predict": True,
    "lead_s": "auto",  # seconds, or "auto"
    # auto: added to the measured round trip (s): the IMU's part of the path it does not
    # see, the age of the BNO055's outputs when the board reads them (updated every 10 ms on
    # the chip's own clock: 0-10 ms, 5 on average; law.py)
    "lead_extra_s": 0.005,
    "predict_accel": True,  # prediction also uses the angular acceleration (gyro differences)
    "alpha_tau_s": 0.01,  # its low-pass time constant (s)
    "feed_forward": True,
    "heave": False,
    "heave_corner": 0.3,  # rad/s: the heave estimate's high-pass corner (ζ 0.7)
    "heave_follow": 2.0,  # 1/s: how fast the commanded heave pulls to the estimate
    "heave_budget": 0.9,  # share of v_max the legs may use for tilt + heave
    "heave_limit": L.HEAVE_LIMIT,  # m
    "limits_deg": (5.0, 5.0, 10.0),  # roll, pitch, yaw
    "heading_tau_s": 2.0,  # s: the yaw reference follows the boat's heading (None: fixed)
    # the legs' speed budget: each leg's learned speed each way, from the boards' status
    # ("legs": {"<leg>": {"v_out_mm_s", "v_in_mm_s"}}); v_max for a leg not reported (the
    # speed its board is configured with), and never above v_cap (None: no cap)
    "v_max": L.V_MAX,  # m/s (datasheet 72.1 mm/s)
    "v_cap": None,  # m/s
    "lift": True,  # the limiter's lift: a few mm of heave for legs short of retract speed
    "margin_pulses": L.MARGIN_PULSES,  # kept from both ends of the soft range
    "ramp_s": 2.0,
    "nominal_dt": 0.01,  # s, the IMU period when stamps are missing
    # sequencing
    # sent to every leg before homing (None: the boards' own): following a moving set point
    # with its speed fed forward wants a stiffer position loop than the boards' default,
    # tuned for steps (p 12/s: no overshoot); 60/s in the emulated platform (bench/compensation.py)
    "gains": {"position": {"p": 60.0}},
    "park": 100.0,
    "park_tol": 3.0,
    "wait_s": 30.0,  # step timeouts
    "gains_s": 5.0,
    "home_s": 90.0,
    "park_s": 30.0,
    "drive_s": 3.0,  # every motor board to report DRIVE after the drive command
    # the watch in DRIVE (SPEC §9.3; README "The controller watches its boards")
    "heartbeat_s": 0.25,  # a motor board's P_Controller_State silent this long: hold ...
    "ride_through_s": 2.0,  # ... and, the gap not over, this long: abort (holds.py)
    "rearm_every_s": 0.25,  # in a gap, drive re-sent this often to a board not confirming it
    "imu_late_s": 0.03,  # an IMU sample this much later than usual: predicted further ...
    "imu_bridge": True,  # ... and the IMU silent this long: set points predicted on
    "imu_hold_s": 0.2,  # the IMU silent this long: hold the legs still ...
    "imu_abort_s": 2.0,  # ... and this long: abort (a BNO055 reset takes 1.1-1.35 s)
    "resume_ramp_s": 0.25,  # a hold over: ramp in again over this
    "hold_every_s": 0.02,  # in a hold, the held set point sent this often: no board times
    # out, and a board's downlink carries data, so that the broker's TCP repairs a loss by
    # fast retransmit within three of them once the air is back (holds.py)
    "duration_s": None,  # stop cleanly after this long in DRIVE (None: run until stopped)
    "status_s": 1.0,
}


def boards_from(spec):
    """[(node, (legs))] from [(node, legs)], [{"node", "legs"}, ...], {node: legs} or
    ["motor1:1,2", ...]; every leg 1..6 exactly once."""
    if isinstance(spec, dict):
        items = list(spec.items())
    else:
        items = []
        for b in spec:
            if isinstance(b, str):
                node, _, legs = b.partition(":")
                items.append((node, [int(x) for x in legs.split(",") if x]))
            elif isinstance(b, dict):
                items.append((b["node"], b["legs"]))
            else:
                items.append((b[0], b[1]))
    out = [(str(n), tuple(int(x) for x in legs)) for n, legs in items]
    legs = sorted(x for _, ls in out for x in ls)
    if legs != [1, 2, 3, 4, 5, 6]:
        raise ValueError("the boards must drive legs 1..6 once each, got %s" % (out,))
    return out
