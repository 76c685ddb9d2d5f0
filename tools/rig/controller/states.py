"""The platform's sequence (sequencer.py): one state for the whole platform."""

import enum


class State(enum.StrEnum):
    """A StrEnum: each state equals its name as a string ("DRIVE"), on the wire and in logs."""

    WAIT_BOARDS = "WAIT_BOARDS"  # every board online, none in ERROR, the IMU streaming
    GAINS = "GAINS"  # the configured gains sent, until the boards' states show them
    HOMING = "HOMING"  # every motor board homes (through START to IDLE, homed)
    PARKING = "PARKING"  # every leg to the park position
    DRIVE = "DRIVE"  # one set point message per IMU sample
    STOPPED = "STOPPED"  # a clean stop: every motor board told to stop
    ABORTED = "ABORTED"  # a fault: every motor board told to stop; `reason` says why
