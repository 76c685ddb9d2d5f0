"""host_emulator.network: the ESP32 station interface on the emulator clock."""

import pytest

from host_emulator import clock
from host_emulator import network


@pytest.fixture
def vclock():
    old = clock.get()
    c = clock.use(clock.VirtualClock())
    network.environment.reset()
    network.environment.ssid = "boat"
    network.environment.password = "secret"
    yield c
    network.environment.reset()
    clock.use(old)


def at_ms(c, ms):
    c.advance_to(int(ms * 1000))


def test_esp32_constants():
    # ports/esp32/modnetwork.h, modnetwork_globals.h; ESP-IDF wifi_err_reason_t
    assert (network.STA_IF, network.AP_IF) == (0, 1)
    assert (network.WLAN.IF_STA, network.WLAN.IF_AP) == (0, 1)
    assert (network.STAT_IDLE, network.STAT_CONNECTING, network.STAT_GOT_IP) == (1000, 1001, 1010)
    assert network.STAT_NO_AP_FOUND == 201
    assert network.STAT_WRONG_PASSWORD == 202
    assert network.STAT_CONNECT_FAIL == 203


def test_wlan_is_a_singleton_per_interface(vclock):
    assert network.WLAN() is network.WLAN(network.STA_IF)
    assert network.WLAN(network.AP_IF) is not network.WLAN()
    with pytest.raises(ValueError):
        network.WLAN(5)


def test_connect_before_active_raises_like_esp32(vclock):
    wlan = network.WLAN(network.STA_IF)
    assert wlan.active() is False
    with pytest.raises(OSError, match="Wifi Not Started"):
        wlan.connect("boat", "secret")
    assert wlan.status() == network.STAT_IDLE


def test_connect_is_non_blocking_and_completes_after_delay(vclock):
    wlan = network.WLAN()
    assert wlan.active(True) is True
    assert wlan.status() == network.STAT_IDLE
    wlan.connect("boat", "secret")
    assert wlan.status() == network.STAT_CONNECTING and not wlan.isconnected()
    assert wlan.ifconfig() == ("0.0.0.0",) * 4
    at_ms(vclock, 299.999)
    assert not wlan.isconnected()
    at_ms(vclock, 300)
    assert wlan.isconnected() and wlan.status() == network.STAT_GOT_IP
    env = network.environment
    assert wlan.ifconfig() == (env.ip, env.netmask, env.gateway, env.dns)
    assert wlan.ipconfig("addr4") == (env.ip, env.netmask)
    assert wlan.config("ssid") == "boat"


def test_connect_delay_is_configurable(vclock):
    network.environment.connect_delay_ms = 50
    wlan = network.WLAN()
    wlan.active(True)
    wlan.connect("boat", "secret")
    at_ms(vclock, 49)
    assert not wlan.isconnected()
    at_ms(vclock, 50)
    assert wlan.isconnected()


def test_wrong_password_never_connects(vclock):
    wlan = network.WLAN()
    wlan.active(True)
    wlan.connect("boat", "wrong")
    assert wlan.status() == network.STAT_CONNECTING
    at_ms(vclock, 300)
    assert wlan.status() == network.STAT_WRONG_PASSWORD
    at_ms(vclock, 60_000)  # it keeps retrying (reconnects=-1) but never gets in
    assert not wlan.isconnected() and wlan.status() == network.STAT_WRONG_PASSWORD


def test_unknown_ssid_gives_no_ap_found(vclock):
    wlan = network.WLAN()
    wlan.active(True)
    wlan.connect("other-boat", "secret")
    at_ms(vclock, 1000)
    assert wlan.status() == network.STAT_NO_AP_FOUND and not wlan.isconnected()


def test_reconnects_limits_attempts(vclock):
    wlan = network.WLAN()
    wlan.active(True)
    assert wlan.config("reconnects") == -1  # default: retry forever
    wlan.config(reconnects=2)
    assert wlan.config("reconnects") == 2
    network.environment.up = False
    wlan.connect("boat", "secret")
    at_ms(vclock, 899)  # attempts end at 300, 600, 900 ms
    assert wlan.status() == network.STAT_NO_AP_FOUND
    at_ms(vclock, 1000)
    network.environment.up = True
    at_ms(vclock, 5000)
    assert not wlan.isconnected()  # 1 + 2 retries used up before the AP came back
    wlan.connect()  # a new connect() (same ssid/key) starts over
    at_ms(vclock, 5300)
    assert wlan.isconnected()


def test_ap_loss_and_return(vclock):
    env = network.environment
    wlan = network.WLAN()
    wlan.active(True)
    wlan.connect("boat", "secret")
    at_ms(vclock, 300)
    assert wlan.isconnected()
    at_ms(vclock, 1000)
    env.up = False
    assert not wlan.isconnected()
    assert wlan.status() == network.STAT_CONNECTING  # beacon timeout, retrying
    at_ms(vclock, 1300)
    assert wlan.status() == network.STAT_NO_AP_FOUND
    at_ms(vclock, 2000)
    env.up = True
    at_ms(vclock, 2100)
    assert not wlan.isconnected()  # retries end at 1300, 1600, 1900, 2200 ms
    at_ms(vclock, 2400)
    assert wlan.isconnected() and wlan.status() == network.STAT_GOT_IP


def test_disconnect_and_deactivate(vclock):
    wlan = network.WLAN()
    wlan.active(True)
    wlan.connect("boat", "secret")
    at_ms(vclock, 300)
    wlan.disconnect()
    assert not wlan.isconnected() and wlan.status() == network.STAT_IDLE
    at_ms(vclock, 5000)
    assert not wlan.isconnected()  # no reconnection after disconnect()
    wlan.connect()
    assert wlan.status() == network.STAT_IDLE  # ESP32: the ASSOC_LEAVE reason lingers
    at_ms(vclock, 5300)
    assert wlan.isconnected()
    wlan.active(False)
    assert not wlan.isconnected() and wlan.active() is False
    with pytest.raises(OSError, match="Wifi Not Started"):
        wlan.disconnect()


def test_config_queries(vclock):
    wlan = network.WLAN()
    assert wlan.config("hostname") == "mpy-esp32" == network.hostname()
    wlan.config(hostname="motor1")
    assert wlan.config("hostname") == "motor1" == network.hostname()
    mac = wlan.config("mac")
    assert isinstance(mac, bytes) and len(mac) == 6
    with pytest.raises(ValueError):
        wlan.config(mac=b"123")
    with pytest.raises(ValueError, match="unknown config param"):
        wlan.config("nonsense")
    with pytest.raises(TypeError):
        wlan.config("mac", hostname="x")
    with pytest.raises(ValueError):
        wlan.ipconfig("nonsense")


def test_environment_reset(vclock):
    wlan = network.WLAN()
    wlan.active(True)
    wlan.config(hostname="x", reconnects=0)
    wlan.connect("boat", "secret")
    at_ms(vclock, 300)
    network.environment.up = False
    network.environment.reset()
    assert network.environment.up and network.environment.connect_delay_ms == 300
    assert network.environment.ssid is None and network.environment.password is None
    assert wlan.active() is False and not wlan.isconnected()
    assert wlan.config("reconnects") == -1 and network.hostname() == "mpy-esp32"
    wlan.active(True)
    wlan.connect("anything", "goes")  # ssid/password None: any AP/key accepted
    at_ms(vclock, 600)
    assert wlan.isconnected()
