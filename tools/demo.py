"""The demo: an emulated motor board and the IMU board in real time, over MQTT.

    ./demo [--seconds 20] [--broker HOST:PORT] [--start-mm 40,70] [--sea sine]
    .venv/bin/python -m tools.demo --help

It starts an MQTT broker (amqtt, embedded in this process, 127.0.0.1 at a free port; or uses
the one given with --broker), boots the motor board's firmware unmodified in the emulator
(`python -m host_emulator.run`, its actuators at --start-mm) and the IMU board's beside it
(its BNO055 model moved by the emulated --sea), and then does what the host does: waits for
both boards (the IMU board configured and publishing), sends `home`, waits for IDLE and both legs parked at 100
pulses, sends `drive`, streams set points at 50 Hz for --seconds (legs 1 and 2 on smooth
sines around 150 pulses, faded in from park, set_point_dot their analytic derivative),
sends `stop` and prints the tracking error per leg and the IMU stream's figures (rate, gaps,
the boat's peak tilt). The boards' console lines are shown prefixed with "board | " and
"imu   | ", the host's with "host  | ".

Exit code 0 on success; 1 if a step timed out or the board failed (the message says which);
130 on Ctrl-C. The board process and the embedded broker are shut down in every case.
"""

import argparse
import math
import sys
import threading
import time

from tools.realtime import (BoardProcess, Host, StepTimeout, board_config, imu_config,
                            legs_vector)

MM_PER_PULSE = 1.27  # one hall pulse of the actuator (SPEC §3)
NODE = "motor1"
IMU_NODE = "imu"
LEGS = (1, 2)
PARK = 100.0  # IDLE position, pulses (firmware default)
PARK_TOL = 3.0
SOFT_MAX = 354.0  # soft range 0 ... 354 pulses (SPEC §9.3)
LEG_SPEED = 112.0 / MM_PER_PULSE  # pulses/s at 90 % duty (firmware default v_max_mm_s)

_print_lock = threading.Lock()


def say(prefix, text):
    with _print_lock:
        print("%s | %s" % (prefix, text), flush=True)


class DemoFailed(Exception):
    pass


class BoardDied(DemoFailed):
    pass


# --- the set point stream -----------------------------------------------------------------

class Sines:
    """Leg k: x(t) = p0_k + s(t)·(c + a·sin(ω t + φ_k) − p0_k), where s is a smoothstep
    fade-in over `fade` seconds from where the leg stands (p0_k, default park); dx/dt
    analytic."""

    def __init__(self, center, amplitude, period, fade, phases, p0=None):
        self.c, self.a, self.w, self.fade = center, amplitude, 2 * math.pi / period, fade
        self.phases = phases
        self.p0 = dict(p0) if p0 else {leg: PARK for leg in phases}

    def __call__(self, t):
        if self.fade > 0 and t < self.fade:
            x = t / self.fade
            s, sd = 3 * x * x - 2 * x ** 3, (6 * x - 6 * x * x) / self.fade
        else:
            s, sd = 1.0, 0.0
        sp, dot = {}, {}
        for leg, phi in self.phases.items():
            g = self.c + self.a * math.sin(self.w * t + phi)
            gd = self.a * self.w * math.cos(self.w * t + phi)
            p0 = self.p0[leg]
            sp[leg] = p0 + s * (g - p0)
            dot[leg] = sd * (g - p0) + s * gd
        return sp, dot

    def peak_speed(self, seconds):
        n = int(max(seconds, self.fade) * 1000) + 1
        return max(abs(v) for i in range(n) for v in self(i / 1000.0)[1].values())


class Tracking:
    """Tracking error per leg from the board's P_Controller_State (error = set_point −
    process_value, pulses) while the host streams and the board is in DRIVE."""

    def __init__(self, legs):
        self.legs = legs
        self.active = False
        self.sq = {leg: 0.0 for leg in legs}
        self.max = {leg: 0.0 for leg in legs}
        self.n = {leg: 0 for leg in legs}
        self.errors = []
        self._lock = threading.Lock()

    def on_message(self, topic, body, t):
        if topic == "stewart/node/%s/error" % NODE:
            with self._lock:
                self.errors.append(body)
            say("host ", "board error: %s" % (body,))
            return
        if not self.active or not isinstance(body, dict) or body.get("state") != "DRIVE":
            return
        for leg in self.legs:
            if topic == "stewart/M%d/P_Controller_State" % leg:
                e = float(body["set_point"]) - float(body["process_value"])
                with self._lock:
                    self.sq[leg] += e * e
                    self.max[leg] = max(self.max[leg], abs(e))
                    self.n[leg] += 1

    def rms(self, leg):
        return math.sqrt(self.sq[leg] / self.n[leg]) if self.n[leg] else float("nan")


class ImuWatch:
    """The IMU board's stream as the host receives it: message count, largest gap between
    header stamps (board time), the boat's latest roll and pitch (SPEC §4 ZYX), calibration."""

    def __init__(self):
        self.active = False
        self.n = 0
        self.first_t = self.last_t = None
        self.max_gap = 0.0
        self.last_stamp = None
        self.roll = self.pitch = float("nan")
        self.peak_tilt = 0.0
        self.calibration = None
        self._lock = threading.Lock()

    def on_message(self, topic, body, t):
        if topic == "stewart/imu/calibration":
            self.calibration = body
        if topic != "stewart/imu" or not isinstance(body, dict):
            return
        o = body["orientation"]
        w, x, y, z = o["w"], o["x"], o["y"], o["z"]
        roll = math.degrees(math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
        pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
        with self._lock:
            self.roll, self.pitch = roll, pitch
            if not self.active:
                return
            stamp = body["header"]["stamp"]
            if self.last_stamp is not None:
                self.max_gap = max(self.max_gap, stamp - self.last_stamp)
            self.last_stamp = stamp
            self.n += 1
            self.first_t = t if self.first_t is None else self.first_t
            self.last_t = t
            self.peak_tilt = max(self.peak_tilt, math.hypot(roll, pitch))

    def rate(self):
        span = (self.last_t or 0) - (self.first_t or 0)
        return (self.n - 1) / span if self.n > 1 and span > 0 else float("nan")


# --- the host's steps ---------------------------------------------------------------------

def parse_broker(text):
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise argparse.ArgumentTypeError("expected HOST:PORT, e.g. 127.0.0.1:1883")
    return host, int(port)


def parse_mm(text):
    try:
        xs = [float(x) for x in text.split(",")]
    except ValueError:
        xs = []
    if len(xs) != 2 or any(not 0 <= x <= 400 for x in xs):
        raise argparse.ArgumentTypeError("expected two positions in mm, e.g. 40,70")
    return xs


class _HelpFormatter(argparse.RawDescriptionHelpFormatter,
                     argparse.ArgumentDefaultsHelpFormatter):
    pass


def build_parser():
    ap = argparse.ArgumentParser(
        prog="demo", description=__doc__.split("\n\n", 1)[1],
        epilog="Examples:\n  ./demo\n  ./demo --seconds 60 --start-mm 10,200\n"
               "  ./demo --broker 127.0.0.1:1883     (e.g. a local mosquitto)\n"
               "  .venv/bin/python -m tools.demo --seconds 5",
        formatter_class=_HelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0,
                    help="how long to stream the demo set points (DRIVE), s")
    ap.add_argument("--broker", type=parse_broker, metavar="HOST:PORT",
                    help="use this MQTT broker instead of the embedded one (amqtt)")
    ap.add_argument("--start-mm", type=parse_mm, default="40,70", metavar="A,B",
                    help="actuator positions at power-up, mm (homing finds the end stops)")
    ap.add_argument("--sea", choices=["sine", "irregular", "still"], default="sine",
                    help="the boat's motion the IMU board measures")
    ap.add_argument("--rate", type=float, default=50.0, help="set point rate, Hz")
    ap.add_argument("--center", type=float, default=150.0, help="sine centre, pulses")
    ap.add_argument("--amplitude", type=float, default=40.0, help="sine amplitude, pulses")
    ap.add_argument("--period", type=float, default=8.0, help="sine period, s")
    ap.add_argument("--fade", type=float, default=4.0,
                    help="fade-in from the park position to the sines, s")
    ap.add_argument("--print-every", type=float, default=0.5, help="progress line period, s")
    ap.add_argument("--timeout", type=float, default=30.0,
                    help="longest wait for any one step (online, homing, parking, ...), s")
    return ap


def check_args(ap, args):
    if args.seconds <= 0 or args.rate <= 0 or args.period <= 0 or args.fade < 0:
        ap.error("--seconds, --rate and --period must be > 0, --fade >= 0")
    lo, hi = args.center - args.amplitude, args.center + args.amplitude
    if not (0 <= min(lo, PARK) and max(hi, PARK) <= SOFT_MAX):
        ap.error("the sines leave the soft range 0 ... %g pulses" % SOFT_MAX)


def run(args, board_holder):
    t_start = time.monotonic()
    status_topic = "stewart/node/%s/status" % NODE
    phases = {1: 0.0, 2: 2 * math.pi / 3}
    stream = Sines(args.center, args.amplitude, args.period, args.fade, phases)
    peak = stream.peak_speed(args.seconds)
    if peak > 0.8 * LEG_SPEED:
        raise DemoFailed("the set points need %.0f pulses/s, more than 80 %% of the leg speed "
                         "(%.0f pulses/s): use a longer --period or --fade, or a smaller "
                         "--amplitude" % (peak, LEG_SPEED))
    host_addr, broker = args.broker, None
    if host_addr is None:
        from host_emulator.brokers import start_embedded
        broker = start_embedded()
        board_holder.append(broker)
        host_addr = (broker.host, broker.port)
        say("host ", "embedded MQTT broker (amqtt) on %s:%d" % host_addr)
    else:
        say("host ", "MQTT broker %s:%d" % host_addr)

    try:
        host = Host(host_addr[0], host_addr[1], client_id="demo-host")
    except OSError as e:
        raise DemoFailed("cannot reach the MQTT broker at %s:%d: %s" % (host_addr + (e,)))
    board_holder.append(host)
    tracking = Tracking(LEGS)
    host.listeners.append(tracking.on_message)

    t_boot = time.monotonic()
    say("host ", "starting emulated motor board %s (legs %s, actuators at %s mm)"
        % (NODE, list(LEGS), ",".join("%g" % x for x in args.start_mm)))
    board = BoardProcess(board_config(host_addr[0], host_addr[1], node=NODE, legs=LEGS),
                         start_mm=args.start_mm, echo=lambda line: say("board", line))
    board_holder.append(board)
    imu_watch = ImuWatch()
    host.listeners.append(imu_watch.on_message)
    say("host ", "starting emulated IMU board %s (BNO055 model on the %s sea)"
        % (IMU_NODE, args.sea))
    imu_board = BoardProcess(imu_config(host_addr[0], host_addr[1], node=IMU_NODE),
                             echo=lambda line: say("imu  ", line), extra_args=("--sea", args.sea))
    board_holder.append(imu_board)

    def wait(predicate, what, timeout=args.timeout):
        def check():
            for b, name in ((board, "motor board"), (imu_board, "IMU board")):
                if not b.alive():
                    raise BoardDied("the %s process exited (code %s) while waiting for %s"
                                    % (name, b.proc.returncode, what))
            return predicate()
        return host.wait(check, timeout, what)

    def status():
        return host.status(NODE)

    # A status that arrived after the boot (a retained one from an earlier run does not count).
    wait(lambda: any(b.get("online") is True for _, _, b in host.since(t_boot, status_topic)
                     if isinstance(b, dict)), "the board online (status on %s)" % status_topic)
    say("host ", "board online: state %s, homed %s" % (status()["state"], status()["homed"]))
    imu_status = "stewart/node/%s/status" % IMU_NODE
    wait(lambda: any(isinstance(b, dict) and b.get("state") == "RUN"
                     for _, _, b in host.since(t_boot, imu_status)),
         "the IMU board running (state RUN on %s)" % imu_status)
    say("host ", "IMU board running: %s offsets, stewart/imu at 100 Hz"
        % host.status(IMU_NODE).get("offsets"))

    say("host ", "-> home")
    host.cmd("home")
    wait(lambda: status().get("state") == "IDLE" or status().get("state") == "ERROR",
         "homing done (state IDLE)")
    if status().get("state") == "ERROR":
        raise DemoFailed("the board went to ERROR while homing: %s" % status())
    wait(lambda: host.parked(LEGS, PARK, PARK_TOL) and all(
        abs(host.p_state(leg)["process_value_dot"]) < 1e-3 for leg in LEGS),
        "both legs parked at %g ± %g pulses and standing still" % (PARK, PARK_TOL))
    say("host ", "IDLE, parked: M1 %.1f, M2 %.1f pulses"
        % tuple(host.p_state(leg)["process_value"] for leg in LEGS))

    say("host ", "-> drive")
    host.cmd("drive")
    wait(lambda: status().get("state") == "DRIVE", "state DRIVE")
    stream.p0 = {leg: host.p_state(leg)["process_value"] for leg in LEGS}  # fade in from here
    say("host ", "streaming set points at %g Hz for %g s: sines %g ± %g pulses, period %g s, "
        "fade-in %g s, peak speed %.0f pulses/s (%.0f mm/s)"
        % (args.rate, args.seconds, args.center, args.amplitude, args.period, args.fade,
           peak, peak * MM_PER_PULSE))

    period = 1.0 / args.rate
    t0 = time.monotonic()
    tick, next_print, sent = t0, t0, 0
    tracking.active = True
    imu_watch.active = True
    while True:
        now = time.monotonic()
        t = now - t0
        if t >= args.seconds:
            break
        sp, dot = stream(t)
        host.setpoints(legs_vector(sp, PARK), legs_vector(dot, 0.0), stamp=round(t, 4))
        sent += 1
        st = status()
        if st.get("state") != "DRIVE" or st.get("halted") is not None or not board.alive():
            raise DemoFailed("the board left DRIVE while following the set points: %s" % st)
        if now >= next_print:
            next_print += args.print_every
            parts = []
            for leg in LEGS:
                s = host.p_state(leg) or {}
                parts.append("M%d sp %6.1f pv %6.1f err %+5.1f" % (
                    leg, s.get("set_point", float("nan")),
                    s.get("process_value", float("nan")),
                    s.get("set_point", float("nan")) - s.get("process_value", float("nan"))))
            say("host ", "%6.2f s  %-5s  %s  |  boat roll %+5.2f° pitch %+5.2f°"
                % (now - t_start, st.get("state"), "  |  ".join(parts), imu_watch.roll,
                   imu_watch.pitch))
        tick += period
        delay = tick - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.5:  # fell far behind (a stalled machine): do not burst to catch up
            tick = time.monotonic()
    tracking.active = False
    imu_watch.active = False

    say("host ", "-> stop (%d set points sent)" % sent)
    host.cmd("stop")
    wait(lambda: status().get("halted") == "stop", "the board halted after stop")
    say("host ", "stopped: state %s, halted %s" % (status()["state"], status()["halted"]))

    # What the board sent (the host's own set points and commands come back on stewart/#).
    own = ("stewart/setpoints", "stewart/cmd")
    counts = dict(host.counts)
    total = sum(n for topic, n in counts.items()
                if topic not in own and not topic.endswith(("/cmd", "_Setting")))
    states = sum(n for topic, n in counts.items() if "_Controller_State" in topic)
    legs = []
    for leg in LEGS:
        rms, mx = tracking.rms(leg), tracking.max[leg]
        legs.append("M%d rms %.2f pulses (%.2f mm), max %.2f pulses (%.2f mm), %d samples"
                    % (leg, rms, rms * MM_PER_PULSE, mx, mx * MM_PER_PULSE, tracking.n[leg]))
    say("host ", "summary: tracking error (board's set_point - process_value) over %.1f s "
        "of DRIVE: %s; messages received from the boards %d (%d controller states); "
        "errors seen %d"
        % (args.seconds, "; ".join(legs), total, states, len(tracking.errors)))
    say("host ", "summary: IMU board %d stewart/imu messages at %.1f/s (host clock), largest "
        "gap between stamps %.0f ms (board clock), peak boat tilt %.2f°, calibration %s"
        % (imu_watch.n, imu_watch.rate(), imu_watch.max_gap * 1000, imu_watch.peak_tilt,
           imu_watch.calibration))
    return 0


def main(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    check_args(ap, args)
    held = []  # broker, host, board: closed in reverse order whatever happens
    code = 1
    try:
        code = run(args, held)
    except StepTimeout as e:
        say("demo ", "ERROR: timed out: %s" % e)
    except DemoFailed as e:
        say("demo ", "ERROR: %s" % e)
    except OSError as e:  # e.g. the broker given with --broker does not answer
        say("demo ", "ERROR: %s" % (e,))
    except KeyboardInterrupt:
        say("demo ", "interrupted (Ctrl-C): shutting down")
        code = 130
    finally:
        for thing in reversed(held):
            try:
                thing.close() if hasattr(thing, "close") else thing.stop()
            except KeyboardInterrupt:
                pass  # a second Ctrl-C: keep shutting down
            except Exception as e:  # shutdown must go on for the rest
                say("demo ", "shutdown of %r failed: %r" % (thing, e))
    if code == 1:
        for thing in held:
            if isinstance(thing, BoardProcess):
                say("demo ", "board process exit code %s" % thing.proc.returncode)
    return code


if __name__ == "__main__":
    sys.exit(main())
