"""Modem sleep (docs/WIFI.md): the emulated WLAN's power save as the ESP32 port's, the
downlink held to the next DTIM beacon while it is on, and the firmware keeping it off."""

import errno
import socket

import pytest

from host_emulator import board as emulated
from host_emulator import clock, network, runtime
from host_emulator.lockstep import BUS_HOST, BUS_PORT, Lockstep
from host_emulator.umqtt import tcp
from support import Rig

DTIM_US = 2 * 100 * 1024  # the emulated AP: DTIM period 2, beacon interval 100 TU


@pytest.fixture
def air():
    network.environment.reset()
    yield network.environment
    network.environment.reset()


def wifi_board(node="motor1"):
    return {
        "node": node,
        "kind": "motor",
        "legs": [1, 2],
        "wifi": {"ssid": "rig", "password": "key"},
        "mqtt": {"host": BUS_HOST, "port": BUS_PORT},
    }


# -- WLAN.config(pm=...) as ports/esp32/network_wlan.c ----------------------------------------


def test_pm_constants_are_the_ports_on_the_class_only(air, vclock):
    w = network.WLAN(network.STA_IF)
    assert (w.PM_NONE, w.PM_PERFORMANCE, w.PM_POWERSAVE) == (0, 1, 2)  # wifi_ps_type_t
    assert not hasattr(network, "PM_NONE")  # the module has none


def test_power_save_is_on_as_esp_idf_boots_and_can_be_turned_off(air, vclock):
    w = network.WLAN(network.STA_IF)
    w.active(True)
    assert w.config("pm") == w.PM_PERFORMANCE  # WIFI_PS_MIN_MODEM
    w.config(pm=w.PM_NONE)
    assert w.config("pm") == w.PM_NONE
    w.config(pm=w.PM_POWERSAVE)
    assert w.config("pm") == w.PM_POWERSAVE


def test_pm_errors(air, vclock):
    w = network.WLAN(network.STA_IF)
    with pytest.raises(OSError, match="Wifi Invalid Mode"):
        w.config(pm=w.PM_NONE)  # before active(True)
    w.active(True)
    with pytest.raises(RuntimeError, match="Wifi Unknown Error 0x0102"):
        w.config(pm=7)  # ESP_ERR_INVALID_ARG
    with pytest.raises(TypeError, match="can't convert str to int"):
        w.config(pm="none")
    with pytest.raises(TypeError, match="can't convert float to int"):
        w.config(pm=0.0)
    with pytest.raises(ValueError, match="unknown config param"):
        w.config("power_save")
    with pytest.raises(TypeError, match="either pos or kw args"):
        w.config("pm", pm=0)
    assert w.config("pm") == w.PM_PERFORMANCE  # nothing above changed it


def test_downlink_waits_for_the_next_dtim_unless_pm_none(air, vclock):
    w = network.WLAN(network.STA_IF)
    w.active(True)
    w.connect("rig", "key")
    vclock.advance_to(1_000_000)
    st = network.station()
    assert st.downlink_wake_us(1_000_000) == 5 * DTIM_US  # 1.024 s: the next DTIM beacon
    assert st.downlink_wake_us(5 * DTIM_US) == 5 * DTIM_US
    air.dtim_period = 1
    assert st.downlink_wake_us(1_000_000) == 10 * 102400
    w.config(pm=w.PM_POWERSAVE)  # listen interval 3 beacons
    assert st.downlink_wake_us(1_000_000) == 4 * 3 * 102400
    w.config(pm=w.PM_NONE)
    assert st.downlink_wake_us(1_000_000) == 1_000_000


# -- the firmware and the bus, in lockstep ------------------------------------------------------


def reply_delay_us(rig):
    """From an invalid set point's publish to the board's refusal reaching the host (the
    uplink is never held: what it measures is the downlink)."""
    rig.run(37)  # off the beacon grid
    t0 = rig.ls.clock.now_us()
    n = len(rig.errors())
    rig.publish("stewart/setpoints", {"set_point": "x"})
    assert rig.run(1000, lambda: len(rig.errors()) > n)
    return rig.ls.clock.now_us() - t0


def test_the_firmware_turns_power_save_off_and_says_so(air):
    rig = Rig(wifi_board())
    try:
        assert rig.board.hw.wifi.pm == network.WLAN.PM_NONE
        assert rig.status()["wifi_pm"] == "none"
        assert reply_delay_us(rig) <= 20_000  # a poll or two
    finally:
        rig.close()


def test_with_power_save_left_on_a_set_point_waits_for_the_beacon(air):
    air.ignore_pm = True  # a firmware that never turns it off
    rig = Rig(wifi_board())
    try:
        assert rig.status()["wifi_pm"] == "performance"
        t0 = rig.ls.clock.now_us() + 37_000
        wake = -(-t0 // DTIM_US) * DTIM_US
        assert reply_delay_us(rig) >= wake - t0 > 20_000
    finally:
        rig.close()


def test_a_board_without_wifi_has_no_radio_to_sleep(air):
    rig = Rig()
    try:
        assert rig.status()["wifi_pm"] is None
        assert reply_delay_us(rig) <= 20_000
    finally:
        rig.close()


def test_lockstep_gives_every_board_its_wifi_and_the_firmware_keeps_each_awake(air):
    ls = Lockstep(wifi={"ssid": "rig"}, sleep=True)
    try:
        motor = ls.add_motor_board(ls.board_config())
        imu = ls.add_imu_board()
        assert ls.run(3000, lambda: motor.node.link.connected and imu.node.link.connected)
        assert motor.hw.wifi is not imu.hw.wifi  # a radio each
        assert motor.hw.wifi.pm == imu.hw.wifi.pm == network.WLAN.PM_NONE
    finally:
        ls.close()


class _Radio:
    """A station stub: asleep (what reaches the AP waits an hour) or awake."""

    active = True

    def __init__(self, asleep):
        self.asleep = asleep

    def downlink_wake_us(self, t_us):
        return t_us + 3_600_000_000 if self.asleep else t_us


@pytest.mark.parametrize("asleep", [True, False])
def test_the_tcp_path_holds_what_reaches_a_sleeping_radio(asleep):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    with runtime.installed(clock.RealClock()):
        hw = emulated.EmulatedBoard("radio")
        hw.wifi = _Radio(asleep)
        with hw.active():
            s = tcp.TcpStream()
            s.connect(srv.getsockname())
        peer, _ = srv.accept()
        try:
            peer.sendall(b"\x30\x05hello")
            s.settimeout(0.1)
            if asleep:
                with pytest.raises(OSError) as e:  # the port's wait (0.2 s) runs out first
                    s.read(7)
                assert e.value.errno == errno.ETIMEDOUT
                s.setblocking(False)
                assert s.read(7) is None  # in the air, not on the board
            else:
                assert s.read(7) == b"\x30\x05hello"
        finally:
            peer.close()
            s.close()
            srv.close()
