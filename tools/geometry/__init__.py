"""Geometry of the platform: kinematics and the pose limiter. Plain `math`, no I/O, no other
project import: the host tools, the emulator and the MicroPython VM all import it."""
