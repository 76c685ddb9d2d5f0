"""The demo: the whole emulated platform in real time, over MQTT, compensating the sea.

    ./demo [--seconds 30] [--broker HOST:PORT] [--sea NAME] [--seed 1] [--plot PNG]
    .venv/bin/python -m tools.dev.demo --help

It starts an MQTT broker (amqtt, embedded in this process, 127.0.0.1 at a free port; or uses
the one given with --broker), boots four boards' firmware unmodified in the emulator, each in
its own process on one shared clock (`python -m host_emulator.run --epoch-ns`): motor1 (legs
1, 2), motor2 (3, 4), motor3 (5, 6), their actuators at seeded random positions, and the IMU
board, its BNO055 model moved by the emulated --sea (its own fusion of its sensors, 0.5 m
above the boat's centre of rotation; --ideal-imu, --lever-arm). Then the platform controller
(tools/rig/controller/, in this process) does what the host does: waits for the boards, homes
them, parks the six legs and drives them against the boat's motion for --seconds, then
stops. It prints its status every second, state changes and errors (the boards' lines as
"motor1 | ..."), and the legs' speed budget when it has changed (tools/dev/console.py);
--verbose prints every line.

At the end it prints the figures, from ground truth (the boards' actuator traces, forward
kinematics, the same sea at the same emulator time; tools/dev/platform_figures.py) over the
DRIVE time after the --settle: rms and peak tilt of the boat and of the platform, the
compensation ratio 1 - rms(platform)/rms(boat), the peak leg speed used, the latency IMU
sample -> PWM update (p50, p99; from probes on the boards) and the messages per second; and
writes a PNG of the boat's and the platform's tilt against time (--plot).

Exit code 0 on success; 1 if a step timed out or a board failed (the message says which);
130 on Ctrl-C. The board processes and the embedded broker are shut down in every case.

For a bench: `run_realtime(broker_host, broker_port, seconds, ...)` does all of it on a
broker of your choice (e.g. tools.dev.brokers.start_mosquitto()) and returns the figures.
"""

import json
import os
import random
import shutil
import socket
import sys
import tempfile
import time

from host_emulator.actuator import ideal as ideal_actuators, spread
from host_emulator import shared_legs
from host_emulator.bno055 import LEVER_ARM_M
from host_emulator.build import Build
from host_emulator.platform import TOP_IMU_NODE, TOP_IMU_TOPICS
from host_emulator.run import make_sea
from tools.dev import platform_figures as F
from tools.dev.brokers import start_embedded
from tools.dev.demo_args import build_parser, lead_text
from tools.dev.console import Console, board_echo, say
from tools.dev.hop import link_text, relay_for, wifi_of
from tools.dev.realtime import BoardProcess, StepTimeout, board_config, imu_config
from tools.rig import controller as C
from tools.rig.recording.tap import RunRecording

MOTOR_BOARDS = (("motor1", (1, 2)), ("motor2", (3, 4)), ("motor3", (5, 6)))
IMU_NODE = "imu"


class DemoFailed(Exception):
    pass


def run_realtime(
    broker_host,
    broker_port,
    seconds,
    sea="sine",
    seed=1,
    v_max=72.1,
    hop_ms=0,
    controller_config=None,
    wifi=None,
    echo=None,
    *,
    settle_s=2.0,
    verbose=False,
    light_telemetry=False,
    keep_dir=None,
    record=None,
    foxglove=None,
    ideal=False,
    ideal_imu=False,
    lever_arm_m=LEVER_ARM_M,
    attitude="own",
    build="drawn",
    top_imu=False,
):
    """Run the emulated platform in real time on the broker at broker_host:broker_port:
    three motor boards and the IMU board (one process each, shared epoch), the platform
    controller over paho (tools.rig.controller.run_with_paho) for `seconds` of DRIVE, then the
    figures from the boards' traces and probes (tools.dev.platform_figures) over DRIVE after
    `settle_s` (the controller's ramp-in).

    sea / seed: the IMU board's sea (and the ground truth's); seed also draws the actuators'
    start positions and their own parameters (host_emulator.actuator.spread: a realistic
    spread around the datasheet's 72.1 mm/s, independent of board.json). v_max: the boards'
    motion.v_max_mm_s and the controller's limit; ideal: the actuators all at v_max instead
    (today's equality, for comparison). build: the platform as built (host_emulator.build:
    "drawn" seeded build errors from `seed`, "designed", or a Build): the IMU's mounting and
    the ground truth's geometry; the controller knows only the design. top_imu: a second IMU
    board (imu2, a fusion mode) on the top plate, the controller measuring the residual with
    it. ideal_imu: the BNO055 model's fused orientation
    is the truth plus noise instead of its own fusion of its sensors (for comparison);
    lever_arm_m: the chip from the boat's centre of rotation (boat frame, m). attitude: "own"
    (the IMU board in AMG, the controller's own estimate with that lever arm: the product's
    choice, docs/ATTITUDE.md) or "chip" (NDOF, the chip's fusion: the thesis'). hop_ms: held
    at the controller per message each way (an emulated WiFi hop, fixed); else wifi: a WiFi
    profile's name (tools/dev/hop.py's WifiHop, docs/WIFI_PROFILES.md; None: no added
    latency). controller_config: overrides tools.rig.controller.DEFAULTS. echo(prefix,
    line): progress, status and console lines (None: silent). verbose: every console line
    (else only state changes, errors and the like). light_telemetry: the motor
    boards' state_hz 20 and the IMU's mag_every 10 (for a broker that cannot keep up).
    keep_dir: write the probe and trace files there (kept) instead of a temporary directory.
    record: an MCAP file for the run (tools.rig.recording: every message, derived channels,
    the ground truth as /truth); foxglove: (host, port) to serve it live; seconds None: until
    Ctrl-C.

    Returns the figures (tools.dev.platform_figures.figures) plus messages_per_s,
    received_per_s, sent_per_s, board_errors (a list), start_mm, controller_state,
    controller_reason and `rows` (the ground truth series, for a plot). Raises DemoFailed
    (the controller aborted, a board died), KeyboardInterrupt (Ctrl-C, after a clean stop)."""
    echo = echo or (lambda prefix, line: None)
    try:  # before any board starts: a board without a broker only retries
        socket.create_connection((broker_host, int(broker_port)), timeout=5).close()
    except OSError as e:
        raise DemoFailed(
            "cannot reach the MQTT broker at %s:%s: %s" % (broker_host, broker_port, e)
        ) from e
    workdir = keep_dir or tempfile.mkdtemp(prefix="demo-platform-")
    os.makedirs(workdir, exist_ok=True)
    boards = []
    console_errors = []
    recording = RunRecording(
        record,
        foxglove,
        run={
            "source": "demo (emulated)",
            "sea": sea,
            "seed": seed,
            "v_max_mm_s": v_max,
            "hop_ms": hop_ms,
            "wifi": None if hop_ms else wifi,
            "imu_fusion": "ideal" if ideal_imu else "chip",
            "attitude": attitude,
            "imu_lever_arm_m": list(lever_arm_m),
        },
    )
    try:
        epoch = time.monotonic_ns()
        rng = random.Random(seed)
        motion = {"v_max_mm_s": v_max}
        imu_section = {"mode": "AMG"} if attitude == "own" else {}
        if light_telemetry:
            motion["state_hz"] = 20
            imu_section["mag_every"] = 10
        files = {}
        params = ideal_actuators(6, v_max) if ideal else spread(seed, 6)
        built = Build.choose(build, seed)
        for line in built.describe():
            echo("demo", line)
        legs_args = ()
        if top_imu:
            legs_file = os.path.join(workdir, "legs.bin")
            shared_legs.create(legs_file)
            legs_args = ("--legs-file", legs_file)
        for node, legs in MOTOR_BOARDS:
            start = (round(rng.uniform(10, 60), 1), round(rng.uniform(10, 60), 1))
            own = params[legs[0] - 1 : legs[1]]
            files[node] = (
                os.path.join(workdir, node + ".probe.jsonl"),
                os.path.join(workdir, node + ".trace.jsonl"),
            )
            echo(
                "demo",
                "starting %s (legs %d, %d; actuators at %g, %g mm, %s mm/s out, "
                "%s in)"
                % (
                    node,
                    legs[0],
                    legs[1],
                    start[0],
                    start[1],
                    "/".join("%.1f" % a["v_max_mm_s"] for a in own),
                    "/".join("%.1f" % (a["v_max_mm_s"] * a["retract_ratio"]) for a in own),
                ),
            )
            cfg = board_config(broker_host, broker_port, node=node, legs=legs, motion=dict(motion))
            boards.append(
                (
                    node,
                    legs,
                    start,
                    BoardProcess(
                        cfg,
                        start_mm=start,
                        v_max=v_max,
                        echo=board_echo(echo, node, verbose, console_errors),
                        extra_args=(
                            "--epoch-ns",
                            str(epoch),
                            "--probe",
                            files[node][0],
                            "--trace",
                            files[node][1],
                            "--actuators",
                            json.dumps(own),
                        )
                        + legs_args,
                    ),
                )
            )
        imus = [(IMU_NODE, imu_section, ())]
        if top_imu:  # on the top plate: the legs' true extensions shared (shared_legs); in
            # a fusion mode (the residual is its orientation)
            top = {k: v for k, v in imu_section.items() if k != "mode"}
            imus.append((TOP_IMU_NODE, dict(top, **TOP_IMU_TOPICS), legs_args))
        for node, section, extra in imus:
            files[node] = (os.path.join(workdir, node + ".probe.jsonl"), None)
            echo(
                "demo",
                "starting %s (BNO055 model on the %s sea%s, on the %s)"
                % (
                    node,
                    sea,
                    ", seed %d" % seed if sea in ("irregular", "swell") else "",
                    "top plate" if extra else "base",
                ),
            )
            icfg = imu_config(
                broker_host, broker_port, node=node, **({"imu": section} if section else {})
            )
            boards.append(
                (
                    node,
                    (),
                    None,
                    BoardProcess(
                        icfg,
                        echo=board_echo(echo, node, verbose, console_errors),
                        extra_args=(
                            "--sea",
                            sea,
                            "--seed",
                            str(seed),
                            "--build",
                            json.dumps(built.as_dict()),
                            "--lever-arm",
                            ",".join(repr(float(v)) for v in lever_arm_m),
                            *(("--ideal-imu",) if ideal_imu else ()),
                            "--epoch-ns",
                            str(epoch),
                            "--probe",
                            files[node][0],
                        )
                        + extra,
                    ),
                )
            )

        def now():
            return (time.monotonic_ns() - epoch) / 1e9  # emulator time: the boards' and sea's

        cfg = {
            "boards": MOTOR_BOARDS,
            "imu": IMU_NODE,
            "top_imu": TOP_IMU_NODE if top_imu else None,
            "v_max": v_max / 1000.0,
            "duration_s": seconds,
            "attitude": attitude,
            "lever_arm": tuple(lever_arm_m),  # the site's boat.imu_lever_arm_m on a rig
        }
        cfg.update(controller_config or {})
        stats = {}
        window = {}  # DRIVE: t0, first/last (t, received, sent)

        def on_status(d):
            echo("controller", C.format_status(d))

        held = []

        def make(publish, now_):
            held.append(
                C.PlatformController(
                    publish, now_, cfg, on_status=on_status, log=lambda s: echo("controller", s)
                )
            )
            return held[0]

        measured, measured_n = [], [0]  # the top IMU's tilt (t, °) in the window

        def on_poll(ctl):
            for node, _, _, b in boards:
                if not b.alive():
                    return ctl.abort("the %s process exited (code %s)" % (node, b.proc.returncode))
            if ctl.state == C.DRIVE:
                mark = (now(), stats["received"], stats["sent"])
                window.setdefault("t0", ctl.drive_t0)
                if "first" not in window and mark[0] >= ctl.drive_t0 + settle_s:
                    window["first"] = mark
                window["last"] = mark
                res = ctl.residual
                if "first" in window and res is not None and res.samples != measured_n[0]:
                    measured_n[0] = res.samples
                    d = res.report(res.last_t)
                    if d["measured"]:
                        measured.append((res.last_t, d["tilt_deg"]))

        code = C.run_with_paho(
            recording.wrap(make),
            broker_host,
            broker_port,
            now=now,
            relay=relay_for(hop_ms, wifi, time.monotonic, seed),
            on_poll=on_poll,
            stats=stats,
            out=lambda line: echo("controller", line),
        )
        ctl = held[0] if held else None
        ctl_state = ctl.state if ctl else None
        ctl_reason = ctl.reason if ctl else None
        if code == 130:
            raise KeyboardInterrupt
        if code != 0:
            raise DemoFailed(
                "the controller %s: %s"
                % (
                    "aborted" if ctl_state == C.ABORTED else "did not run",
                    ctl_reason or "no connection to the broker",
                )
            )
        time.sleep(0.3)  # the stop commands reach the boards; the legs stand still
        echo("demo", "stopping the boards (SIGINT; they write their traces and probes out)")
        for _, _, _, b in boards:
            b.interrupt()
        for node, _, _, b in boards:
            rc = b.stop()
            if rc not in (0, 130, -2):
                echo("demo", "%s exited with code %s" % (node, rc))

        if "first" not in window or "last" not in window:
            raise DemoFailed(
                "DRIVE ended before the settle time (%g s): nothing to measure" % settle_s
            )
        t0, t1 = window["first"][0], window["last"][0]
        traces = {legs: F.read_jsonl(files[node][1]) for node, legs, _, _ in boards if legs}
        events = []
        for node, _, _, _ in boards:
            events += F.read_jsonl(files[node][0])
        s = make_sea(sea, seed)
        rows = F.truth_rows(s, traces, t0, t1, build=built)
        if not rows:
            raise DemoFailed(
                "no ground truth between %.2f and %.2f s: the traces are empty "
                "(%s)"
                % (
                    t0,
                    t1,
                    ", ".join("%s %d lines" % (n, len(traces[l])) for n, l, _, _ in boards if l),
                )
            )
        recording.truth(rows)
        fig = F.figures(rows, F.latency_ms(events, t0, t1))
        if top_imu:
            fig.update(F.residual_figures(measured, rows))
        span = window["last"][0] - window["first"][0]
        rec = window["last"][1] - window["first"][1]
        sent = window["last"][2] - window["first"][2]
        fig.update(
            {
                "messages_per_s": (rec + sent) / span if span > 0 else float("nan"),
                "received_per_s": rec / span if span > 0 else float("nan"),
                "sent_per_s": sent / span if span > 0 else float("nan"),
                "board_errors": console_errors,
                "start_mm": {node: start for node, legs, start, _ in boards if legs},
                "controller_state": ctl_state,
                "controller_reason": ctl_reason,
                "light_telemetry": light_telemetry,
                "sea": sea,
                "seed": seed,
                "v_max": v_max,
                "hop_ms": hop_ms,
                "rows": rows,
                "actuators": params,
                "build": built.as_dict(),
            }
        )
        return fig
    finally:
        recording.close()
        for _, _, _, b in boards:
            try:
                b.interrupt()
            except Exception:
                pass
        for node, _, _, b in boards:
            try:
                b.close()
            except KeyboardInterrupt:
                b.kill()
            except Exception as e:  # shutdown must go on for the rest
                echo("demo", "shutdown of %s failed: %r" % (node, e))
        if keep_dir is None:
            shutil.rmtree(workdir, ignore_errors=True)


def main(argv=None):
    ap = build_parser(__doc__.split("\n\n", 1)[1])
    args = ap.parse_args(argv)
    if args.foxglove:
        args.seconds = None  # until Ctrl-C
        say("demo", "live in Foxglove: open ws://%s:%d; Ctrl-C ends the run" % args.foxglove)
    if (
        (args.seconds is not None and args.seconds <= args.settle)
        or args.settle < 0
        or args.v_max <= 0
        or args.hop_ms < 0
    ):
        ap.error("--seconds must be > --settle >= 0, --v-max > 0 and --hop-ms >= 0")
    controller_config = {} if args.lead_ms is None else {"lead_s": args.lead_ms}
    broker = None
    code = 1
    try:
        if args.broker is None:
            broker = start_embedded()
            host, port = broker.host, broker.port
            say("demo", "embedded MQTT broker (amqtt) on %s:%d" % (host, port))
        else:
            host, port = args.broker
            say("demo", "MQTT broker %s:%d" % (host, port))
        if args.light_telemetry:
            say(
                "demo",
                "light telemetry: motor boards' P/V_Controller_State at 20 Hz, "
                "stewart/mag every 10th IMU sample",
            )
        console = Console(say, verbose=args.verbose)
        try:
            fig = run_realtime(
                host,
                port,
                args.seconds,
                sea=args.sea,
                seed=args.seed,
                v_max=args.v_max,
                hop_ms=args.hop_ms,
                wifi=wifi_of(args),
                controller_config=controller_config,
                echo=console,
                settle_s=args.settle,
                verbose=args.verbose,
                light_telemetry=args.light_telemetry,
                record=args.record,
                foxglove=args.foxglove,
                ideal=args.ideal,
                ideal_imu=args.ideal_imu,
                lever_arm_m=args.lever_arm,
                attitude=args.attitude,
                build="designed" if args.as_designed else "drawn",
                top_imu=args.top_imu,
            )
        finally:
            console.flush()
        title = (
            "%s sea%s, %.0f s of compensation, %s broker%s, lead %s, legs %g mm/s: "
            "ratio %.2f"
            % (
                args.sea,
                " (seed %d)" % args.seed if args.sea in ("irregular", "swell") else "",
                fig["seconds"],
                "amqtt" if broker else "%s:%d" % (host, port),
                link_text(args),
                lead_text(args.lead_ms),
                args.v_max,
                fig["ratio"],
            )
        )
        F.plot(fig["rows"], args.plot, title)
        for line in F.format_figures(fig):
            say("demo", line)
        say(
            "demo",
            "summary: board errors %d%s"
            % (len(fig["board_errors"]), "".join("; %s: %s" % e for e in fig["board_errors"][:5])),
        )
        say("demo", "plot written to %s" % os.path.abspath(args.plot))
        if args.record:
            say(
                "demo",
                "recording written to %s (open it in Foxglove)" % os.path.abspath(args.record),
            )
        code = 0
    except StepTimeout as e:
        say("demo", "ERROR: timed out: %s" % e)
    except DemoFailed as e:
        say("demo", "ERROR: %s" % e)
    except (OSError, RuntimeError) as e:  # the broker does not start / answer
        say("demo", "ERROR: %s" % (e,))
    except KeyboardInterrupt:
        say("demo", "interrupted (Ctrl-C): shut down")
        code = 130
    finally:
        if broker is not None:
            try:
                broker.stop()
            except KeyboardInterrupt:
                pass
            except Exception as e:
                say("demo", "shutdown of the broker failed: %r" % (e,))
    return code


if __name__ == "__main__":
    sys.exit(main())
