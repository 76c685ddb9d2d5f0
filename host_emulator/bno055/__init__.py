"""Bosch BNO055 at register level (FACTS A), fed by a motion source (host_emulator.sea).

    chip = BNO055(sea.SineSea(), placement="P1")
    board.i2c_bus(scl, sda).attach(0x28, chip)

The chip reads the time itself (`clock.now_us()`); nothing has to step it. Everything it
does is a function of the time and of what the master wrote.

The model, by concept:
- registers.py: the register map, values, modes, scales, placements (FACTS A1–A4);
- access.py: transfers (ACK, clock stretching), register writes, mode-switch timing, faults;
- calibration.py: calibration levels, offsets learned and restored;
- outputs.py: the data registers (frames, fusion outputs, noise, ranges);
- fusion.py: the chip's own fusion of its sensors (docs/IMU_MODEL.md);
- stream.py: the chip driven directly (no bus), for benches and tests;
- chip.py: the BNO055 itself (construction, power-on state, resets).

This package exports the chip and the whole register map, as the one module it replaces did.
"""

from host_emulator.bno055.calibration import CALIBRATION
from host_emulator.bno055.chip import BNO055, LEVER_ARM_M
from host_emulator.bno055.outputs import NOISE_SIGMA
from host_emulator.bno055.registers import *  # noqa: F403  (the register map, by name)

__all__ = ["BNO055", "CALIBRATION", "LEVER_ARM_M", "NOISE_SIGMA"]  # and the register map's names
