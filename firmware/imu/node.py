# The IMU board: configure the BNO055, then read it and publish at 100 Hz (SPEC §4, §9.2):
#   stewart/imu              sensor_msgs/Imu (quaternion, rad/s, m/s² gravity removed): the
#                            chip's fusion, in fusion modes only
#   stewart/imu/raw          sensor_msgs/Imu without orientation: the gyroscope (rad/s) and
#                            the accelerometer (m/s², gravity included), every mode; in AMG
#                            (no fusion: rates not held at zero under slow motion, FACTS A8)
#                            the data are uncompensated (DS 3.6) and the node takes the
#                            offsets off itself
#   stewart/mag              sensor_msgs/MagneticField (tesla)
#   stewart/imu/calibration  CALIB_STAT, 1 Hz
#   stewart/imu/offsets      retained: the offsets a calibrate command read from the chip
# (board.json imu.topic and imu.mag_topic: "imu" and "mag" by default; a second IMU board,
# on the top plate, publishes under its own, e.g. stewart/imu2, stewart/imu2/mag, ...)
#
# States: START (the chip is being configured), RUN, FAULT (an I2C failure or a chip that
# lost its configuration: re-initialised after a back-off that doubles), CALIBRATE (reading
# the chip's offsets). Only a sample read this period, from a chip in its mode (a fusion mode:
# with a unit quaternion), is published: never stale data as fresh.
#
# In a WiFi gap the board goes quiet: a PINGREQ after every sample tells it the link is
# stale, and then only PINGREQs go out until the broker answers (_quiet, docs/WIFI.md).
#
# poll() is the whole node; the chip's waits (reset, mode switches) are steps of a
# generator, so the link keeps being served. Reading a sample allocates nothing; formatting
# the messages does.
import json
from time import ticks_add, ticks_diff, ticks_ms

from micropython import const

from common import wire
from common.clock import Every
from common.log import log
from common.node import Node
from imu import bno055
from imu.bno055 import ACC, GYR, LIA, MAG, QUA

START = const(0)
RUN = const(1)
FAULT = const(2)
CALIBRATE = const(3)
STATE_NAMES = ("START", "RUN", "FAULT", "CALIBRATE")

_MAX_SLEEP_MS = const(10)  # the loop wakes at least this often to serve the link
_ERRNO_NAMES = {
    19: "ENODEV: no ACK",
    5: "EIO",
    110: "ETIMEDOUT: clock stretched too long",
    116: "ETIMEDOUT: clock stretched too long",
}  # 110 Linux/internal, 116 newlib


def describe(e):
    if isinstance(e, bno055.BNO055Error):
        return str(e)
    if isinstance(e, OSError) and e.args and e.args[0] in _ERRNO_NAMES:
        return "OSError %d (%s)" % (e.args[0], _ERRNO_NAMES[e.args[0]])
    return repr(e)


class ImuNode(Node):
    kind = "imu"

    def __init__(self, config, chip, link, offsets_file, wdt=None):
        Node.__init__(self, config, link)
        c = self.cfg = config["imu"]
        self.chip = chip
        self.offsets_file = offsets_file
        self.wdt = wdt
        self.state = START
        self.mode = bno055.MODES[c["mode"]]
        stored = offsets_file.load()
        self.offsets = stored if stored is not None else c["offsets"]
        self.offsets_source = "stored" if stored is not None else "config"
        self.samples = 0  # published
        self.skipped = 0  # read, but not fit to publish (fusion starting)
        self.i2c_faults = 0
        self._seq = 0
        now = ticks_ms()
        self._sample = Every(1000 // c["rate_hz"], now)
        self._calibration = Every(c["calibration_ms"], now)
        self._status_every = Every(c["status_ms"], now)
        self._mag_n = 0
        self.quieted = 0  # samples not sent: the link stale (a WiFi gap, docs/WIFI.md)
        self._quiet_probe = Every(c["quiet_probe_ms"], now)
        self._good = 0  # samples since the last (re)configuration
        self._backoff_ms = c["backoff_ms"]
        self._less = ((0, 0, 0),) * 3  # accel, mag, gyro offsets the node takes off (LSB)
        self._retry_ms = now
        self._job = None  # a chip generator being stepped, and what to do when it ends
        self._job_done = None
        self._job_ms = now
        # imu.topic / imu.mag_topic (SPEC §9.2): "imu" / "mag" for the base's IMU board, the
        # node's own name for a second one (the top plate's imu2: stewart/imu2, imu2/mag)
        p = self.prefix + "/"
        self.topic_imu = p + c["topic"]
        self.topic_raw = self.topic_imu + "/raw"
        self.topic_mag = p + c["mag_topic"]
        self.topic_calibration = self.topic_imu + "/calibration"
        self.topic_offsets = self.topic_imu + "/offsets"
        self.command("calibrate", self._cmd_calibrate)
        self.command("reset", self._cmd_reset)
        log(
            "imu",
            "%s boots: BNO055 at 0x%02x, %s, %d Hz, %s offsets"
            % (self.name, chip.address, c["mode"], c["rate_hz"], self.offsets_source),
        )
        self._configure()

    def state_name(self):
        return STATE_NAMES[self.state]

    # -- the loop ---------------------------------------------------------------------------
    def poll(self):
        """Serve the link, step the chip's job or read a sample when due; returns ms to sleep."""
        now = ticks_ms()
        self._uptime.update(now)
        self.link.poll(now)
        wait = _MAX_SLEEP_MS
        if self._job is not None:
            if ticks_diff(now, self._job_ms) >= 0:
                self._step()
            wait = ticks_diff(self._job_ms, ticks_ms())
        elif self.state == RUN:
            if self._sample.due(now):
                self.sample(now)
            wait = self._sample.wait_ms(ticks_ms())
        elif self.state == FAULT:
            if ticks_diff(now, self._retry_ms) >= 0:
                self._configure()
            wait = ticks_diff(self._retry_ms, ticks_ms())
        if self._status_every.due(now):
            self.publish_status()
        if self.wdt is not None:
            self.wdt.feed()
        if wait < 0:
            return 0
        return wait if wait < _MAX_SLEEP_MS else _MAX_SLEEP_MS

    def shutdown(self):
        """Nothing drives anything here; the will tells the host the board is gone."""

    # -- the chip's jobs (configure, read offsets) -------------------------------------------
    def _run(self, job, done, state):
        self._job = job
        self._job_done = done
        self._job_ms = ticks_ms()
        self.state = state
        self._step()

    def _step(self):
        job = self._job
        done = self._job_done
        if job is None or done is None:
            return
        try:
            ms = next(job)
        except StopIteration:
            self._job = None
            done()
            return
        except (OSError, bno055.BNO055Error) as e:  # the bus, the chip: a fault to retry
            self._job = None  # (anything else is a bug: common/loop.py logs it as fatal)
            self._fail(describe(e))
            return
        # the wait counts from the end of the step: its transfers took time of their own
        self._job_ms = ticks_add(ticks_ms(), ms)

    def _configure(self):
        c = self.cfg
        self._run(
            self.chip.configure(self.offsets, c["placement"], self.mode, c["boot_ms"]),
            self._configured,
            START,
        )
        self.publish_status()

    def _configured(self):
        self.fault = None
        # what the data lose: nothing in a fusion mode (the chip compensates them, DS 3.6)
        self._less = (
            ((0, 0, 0),) * 3
            if self.chip.fusion()
            else bno055.output_offsets(self.offsets, self.cfg["placement"])
        )
        self._good = 0
        self.state = RUN
        now = ticks_ms()
        self._sample = Every(self._sample.period_ms, now)
        log(
            "imu",
            "BNO055 configured: %s, placement %s, %s offsets written"
            % (self.cfg["mode"], self.cfg["placement"], self.offsets_source),
        )
        self.publish_status()

    def _fail(self, reason):
        """FAULT: report, then re-initialise after the back-off (doubling up to its max)."""
        self.i2c_faults += 1
        self.fault = reason
        self.state = FAULT
        self._retry_ms = ticks_add(ticks_ms(), self._backoff_ms)
        self.report("i2c", "%s; re-initialising in %d ms" % (reason, self._backoff_ms), force=True)
        self._backoff_ms = min(2 * self._backoff_ms, self.cfg["backoff_max_ms"])
        self.publish_status()

    # -- a sample -----------------------------------------------------------------------------
    def sample(self, now):
        chip = self.chip
        try:
            chip.read()
        except OSError as e:
            self._fail("read failed: " + describe(e))
            return
        if not chip.operating():
            self._fail(
                "the chip left its mode (a reset or brown-out): OPR_MODE reads 0x%02x"
                % chip.opr_mode()
            )
            return
        if chip.sys_status() == 1:  # "system error" (FACTS A1)
            self._fail("the chip reports system error %d (SYS_ERR)" % chip.sys_err())
            return
        fused = chip.fusion()
        if fused and not chip.quaternion_ok():
            self.skipped += 1
            return
        self._good += 1
        if self._good == self.cfg["rate_hz"]:  # a second of good data: the fault is over
            self._backoff_ms = self.cfg["backoff_ms"]
        self.samples += 1
        self._seq += 1
        if not self.link.connected or self._quiet(now):
            return
        stamp = self._uptime.ms / 1000  # poll() brought it up to `now`
        if fused:
            self.publish_imu(stamp)
        self.publish_raw(stamp)
        self._mag_n += 1
        if self._mag_n >= self.cfg["mag_every"]:
            self._mag_n = 0
            self.publish_mag(stamp)
        if self._calibration.due(now):
            self.publish_calibration()
        if self.cfg["stale_ms"]:
            self.link.probe(now)  # behind the sample: its round trip says the link is up

    def _quiet(self, now):
        """True while the link is stale: a PINGREQ has waited more than stale_ms with nothing
        from the broker since (a WiFi gap). Then no sample is sent, only a PINGREQ every
        quiet_probe_ms. In a two-way gap lwIP keeps what the board sends in its 4380-byte
        window (docs/WIFI_PROFILES.md); once it is full nothing goes out after the gap to
        earn the three duplicate ACKs of a fast retransmit, and the uplink stays silent until
        lwIP's timer, 1.0-1.5 s. The full stream (up to ~1230 bytes a sample) fills it in
        36-60 ms; quiet from the second sample into the gap, a 500 ms gap costs at most two
        samples and ~20 PINGREQs (~3470 bytes), room for three more PINGREQs after it,
        whose duplicate ACKs resend the loss; their PINGRESPs bring the full rate back at
        the next sample."""
        stale = self.cfg["stale_ms"]
        if not stale or self.link.unanswered_ms(now) <= stale:
            self._quiet_probe.at(ticks_add(now, self._quiet_probe.period_ms))
            return False
        self.quieted += 1
        if self._quiet_probe.due(now):
            self.link.probe(now)
        return True

    # -- commands -----------------------------------------------------------------------------
    def _cmd_calibrate(self, d):
        wire.only(d, ("cmd", "force", "defaults"), "calibrate")
        force = wire.flag(d.get("force", False), "force")
        if wire.flag(d.get("defaults", False), "defaults"):
            self.offsets_file.clear()
            self.offsets = self.cfg["offsets"]
            self.offsets_source = "config"
            log("imu", "stored offsets removed: the next start writes board.json's")
            self._publish_offsets(False)
            return None
        if self.state != RUN:
            return "the chip is not running (state %s)" % STATE_NAMES[self.state]
        levels = self.chip.calibration()
        if levels != (3, 3, 3, 3) and not force:
            return (
                "not calibrated yet (sys %d, gyro %d, accel %d, mag %d; 3 each): hold it "
                "still, then still on each of 6 faces, then figure-eights (SPEC §4)" % levels
            )
        self._run(self.chip.read_offsets(), self._calibrated, CALIBRATE)
        return None

    def _calibrated(self):
        self.offsets = self.chip.offsets()
        self.offsets_source = "stored"
        stored = True
        try:
            self.offsets_file.save(self.offsets)
        except OSError as e:
            stored = False
            self.report("calibrate", "offsets read but not stored: %r" % e, force=True)
        log("imu", "calibration offsets read: " + bno055.format_offsets(self.offsets))
        self.state = RUN
        self._publish_offsets(stored)
        self.publish_status()

    def _cmd_reset(self, d):
        self._configure()

    # -- publishing ---------------------------------------------------------------------------
    def status(self):
        d = Node.status(self)
        levels = self.chip.calibration()
        d["mode"] = self.cfg["mode"]
        d["offsets"] = self.offsets_source
        d["samples"] = self.samples
        d["skipped"] = self.skipped
        d["i2c_faults"] = self.i2c_faults
        d["i2c_retried"] = self.chip.retried
        d["quieted"] = self.quieted
        d["calibration"] = {
            "sys": levels[0],
            "gyro": levels[1],
            "accel": levels[2],
            "mag": levels[3],
        }
        return d

    def _publish_offsets(self, stored):
        self.link.publish(
            self.topic_offsets,
            json.dumps(
                {
                    "node": self.name,
                    "offsets": self.offsets,
                    "source": self.offsets_source,
                    "stored": stored,
                }
            ),
            True,
        )

    def publish_imu(self, stamp):
        r = self.raw
        q = bno055.QUA_SCALE
        g = bno055.GYR_TO_RAD_S
        a = bno055.LIA_TO_M_S2
        self.link.publish(
            self.topic_imu,
            _IMU
            % (
                self._seq,
                stamp,
                r[QUA + 1] * q,
                r[QUA + 2] * q,
                r[QUA + 3] * q,
                r[QUA] * q,
                r[GYR] * g,
                r[GYR + 1] * g,
                r[GYR + 2] * g,
                r[LIA] * a,
                r[LIA + 1] * a,
                r[LIA + 2] * a,
            ),
        )

    def publish_raw(self, stamp):
        r = self.raw
        g = bno055.GYR_TO_RAD_S
        a = bno055.LIA_TO_M_S2
        acc, _, gyr = self._less
        self.link.publish(
            self.topic_raw,
            _RAW
            % (
                self._seq,
                stamp,
                (r[GYR] - gyr[0]) * g,
                (r[GYR + 1] - gyr[1]) * g,
                (r[GYR + 2] - gyr[2]) * g,
                (r[ACC] - acc[0]) * a,
                (r[ACC + 1] - acc[1]) * a,
                (r[ACC + 2] - acc[2]) * a,
            ),
        )

    def publish_mag(self, stamp):
        r = self.raw
        t = bno055.MAG_TO_TESLA
        m = self._less[1]
        self.link.publish(
            self.topic_mag,
            _MAG
            % (
                self._seq,
                stamp,
                (r[MAG] - m[0]) * t,
                (r[MAG + 1] - m[1]) * t,
                (r[MAG + 2] - m[2]) * t,
            ),
        )

    def publish_calibration(self):
        self.link.publish(
            self.topic_calibration,
            '{"sys": %d, "gyro": %d, "accel": %d, "mag": %d}' % self.chip.calibration(),
        )

    @property
    def raw(self):
        return self.chip.raw


# sensor_msgs/Imu and sensor_msgs/MagneticField (SPEC §9.2). Covariances are all zero: ROS'
# "unknown". linear_acceleration is the chip's gravity-free LIA output, as in the thesis.
_HEADER = '{"header": {"seq": %d, "stamp": %.3f, "frame_id": "imu_bno055"}, '
_UNKNOWN = "[0, 0, 0, 0, 0, 0, 0, 0, 0]"
_IMU = (
    _HEADER + '"orientation": {"x": %.6f, "y": %.6f, "z": %.6f, "w": %.6f}, '
    '"orientation_covariance": ' + _UNKNOWN + ", "
    '"angular_velocity": {"x": %.5f, "y": %.5f, "z": %.5f}, '
    '"angular_velocity_covariance": ' + _UNKNOWN + ", "
    '"linear_acceleration": {"x": %.2f, "y": %.2f, "z": %.2f}, '
    '"linear_acceleration_covariance": ' + _UNKNOWN + "}"
)
# stewart/imu/raw: no orientation (ROS: orientation_covariance[0] = -1), the gyroscope and
# the accelerometer's specific force (gravity included: +9.81 up at rest)
_RAW = (
    _HEADER + '"orientation": {"x": 0, "y": 0, "z": 0, "w": 1}, '
    '"orientation_covariance": [-1, 0, 0, 0, 0, 0, 0, 0, 0], '
    '"angular_velocity": {"x": %.5f, "y": %.5f, "z": %.5f}, '
    '"angular_velocity_covariance": ' + _UNKNOWN + ", "
    '"linear_acceleration": {"x": %.2f, "y": %.2f, "z": %.2f}, '
    '"linear_acceleration_covariance": ' + _UNKNOWN + "}"
)
_MAG = (
    _HEADER + '"magnetic_field": {"x": %.4e, "y": %.4e, "z": %.4e}, '
    '"magnetic_field_covariance": ' + _UNKNOWN + "}"
)
