# Motor-board defaults (SPEC §2, §3, §9.3); board.json's "pins", "gains" and "motion"
# override them key by key.

PINS = {
    "pwm": [15, 16],  # ESCON set value, channel A (M1) and B (M2) — thesis Param_conf.h
    "dir": [2, 33],  # low = extend
    "hall": [21, 22],  # input, pull-up, both edges (docs/MOTOR.md "Position")
    "enable": 19,  # ACTIVE_DRIVE, both ESCONs
    "pwm_hz": 5000,
}

GAINS = {
    # Position loop: error in pulses -> speed set point in pulses/s.
    #   p [1/s], i [1/s²], d [1], i_clamp [pulses/s]. The thesis sent p = 1 to a board
    #   constant of 225 whose units it never fixed; p = 12/s reaches a 50-pulse step within
    #   a pulse in 0.62 s at 112 mm/s and 0.91 s at 72.1 mm/s, with no overshoot
    #   in whole pulses (bench/motor_step.py).
    "position": {"p": 12.0, "i": 0.0, "d": 0.0, "i_clamp": 0.0, "antiwindup": True},
    # Speed loop: error in m/s -> correction in % of full speed, on top of the feed-forward
    #   of the set point (set point / v_max). p [%/(m/s)], i [%/m], d [%·s/m], i_clamp [%].
    #   Thesis values, except d: its Kd = 100 at Ta = 10 ms multiplies the 1.27 mm steps of
    #   the hall speed estimate by 10^4 %/(m/s) per sample, which saturates the output.
    "velocity": {"p": 225.0, "i": 100.0, "d": 0.0, "i_clamp": 15.0, "antiwindup": True},
    "dead_band": 0.002,  # m/s: speed errors this small count as 0 (SPEC §3)
    "velocity_hz": 100,  # the board's control tick
    "position_hz": 100,  # a divisor of velocity_hz (the thesis ran 10 Hz)
}

MOTION = {
    "v_max_mm_s": 112.0,  # speed at 90 % duty: measured on the prototype (datasheet: 72.1);
    # only where learning starts: the board learns each actuator's speed per direction from
    # the hall (motor/estimator.py) and keeps it in learned_file
    "lag_ms": 30,  # ESCON + motor speed lag; signs the hall edges after a reversal
    "slew_ms": 30,  # a reversal: the speed loop's command the other way rises from
    # standstill by full scale in this long at most, while the leg still moves the old way
    # (the ESCON's 30 ms lag; FACTS H); 0 = no limit
    "brake_ms": 240,  # soft range: the speed towards its edge is at most room / brake_ms
    # (no overshoot while brake_ms >= 4 x the actuator's true lag: lags up to 60 ms)
    "edge_fault_limit": 8,  # hall edges contradicting the model since homing: more is a fault
    "learned_file": "learned.json",  # the learned speeds, beside board.json on the flash
    "soft_min": 0,  # pulses; SPEC §9.3 soft range 0.88 … 1.33 m
    "soft_max": 354,
    "park": 100,  # IDLE position, pulses
    "home_speed": 0.3,  # homing: retract at this fraction of full speed
    "home_timeout_ms": 60000,
    "stall_ms": 300,  # driven with no hall edge this long: end stop (START) or fault
    "stall_speed": 0.1,  # "driven" means commanded at least this fraction of full speed
    "link_timeout_ms": 300,  # DRIVE: no valid set point this long -> standstill (SPEC §9.3)
    "debounce_ms": 2,  # the thesis' 5 ms would drop edges above 127 mm/s with both edges
    "tune_duty": 90,  # TUNE step height, % duty (10 … 90)
    "tune_ms": 1000,  # TUNE step length, at most
    "tune_margin": 20,  # pulses kept from soft_max during TUNE
    "state_hz": 50,  # P/V_Controller_State rate, each
    "quiet_state_hz": 6,  # DRIVE, no set point or command for a state period: one
    # P_Controller_State at this rate, the channels in turn, no V state (a WiFi gap must
    # not fill lwIP's window: motor/node.py publish_telemetry)
    "status_ms": 5000,  # retained status refresh
    "wdt_ms": 1200,  # machine.WDT timeout; 0 = no watchdog. Over the longest blocking
    # call (a connect attempt, ~1.0 s on the port), short enough that a hung board's legs
    # stand still within 1.5 s (docs/WIFI.md)
}
