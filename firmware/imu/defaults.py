# IMU-board defaults (SPEC §2, §4); board.json's "pins" and "imu" override them key by key.

PINS = {
    "i2c": 0,  # hardware I2C (FACTS A6: SoftI2C on the ESP32 times out on the BNO055's stretching)
    "scl": 22,  # the ESP32 Arduino Wire pins the thesis used
    "sda": 21,
    "freq": 400000,  # the BNO055's maximum (DS Table 4-8); one burst of 54 bytes takes ~1.3 ms
    "timeout_us": 50000,  # the port clamps it to the peripheral's maximum, ~13 ms (FACTS A6)
    "address": 0x28,
}

# Offsets the thesis averaged over 10 calibrations (SPEC §4, thesis table 5.2), chip LSB units:
# accel 0.01 m/s² (UNIT_SEL m/s²), mag 1/16 µT, gyro 1/16 dps; radii in LSB.
THESIS_OFFSETS = {
    "accel": [-22, -13, -29],
    "mag": [-1820, 230, 70],
    "gyro": [-2, -2, 1],
    "accel_radius": 1000,
    "mag_radius": 816,
}

IMU = {
    "mode": "NDOF",  # bno055.MODES: a fusion mode, or AMG for the controller's own estimate
    "placement": "P1",  # "P0".."P7" (DS p.25) or [AXIS_MAP_CONFIG, AXIS_MAP_SIGN]; P1: as shipped
    "offsets": THESIS_OFFSETS,  # written at every start unless a calibrate command stored others
    "offsets_file": "calibration.json",  # where calibrate stores the chip's offsets
    "topic": "imu",  # <prefix>/<topic> (and .../calibration, .../offsets); a top IMU: its node
    "mag_topic": "mag",  # <prefix>/<mag_topic>; a top IMU: "<node>/mag"
    "rate_hz": 100,  # stewart/imu (the BNO055's fusion rate)
    "mag_every": 1,  # stewart/mag with every n-th sample
    "calibration_ms": 1000,  # stewart/imu/calibration
    "status_ms": 5000,  # retained status refresh
    "boot_ms": 1000,  # wait this long for the chip to answer after power-up or reset
    "retries": 2,  # extra attempts of a failed read within one sample
    "backoff_ms": 100,  # first wait before re-initialising after an I2C fault; doubles ...
    "backoff_max_ms": 5000,  # ... up to this
    "wdt_ms": 5000,  # machine.WDT timeout; 0 = no watchdog
    # quiet in a WiFi gap (docs/WIFI.md): a PINGREQ after every sample; when one has waited
    # more than stale_ms with nothing from the broker, no samples, a PINGREQ every
    # quiet_probe_ms, until anything arrives; stale_ms 0 = never quiet (no probes)
    "stale_ms": 15,
    "quiet_probe_ms": 25,
}
