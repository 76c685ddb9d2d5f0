"""The six actuators' true extensions, shared between the board processes of one real-time
platform (`python -m host_emulator.run`, one process per board): the physics a top plate's
IMU needs (host_emulator.mounted.TopPlate), never a message the product sees.

A file of six little-endian doubles (mm, legs 1..6), mapped by every process: each motor
board writes its two legs at every world step (LegsWriter, a world device), the top IMU's
process reads all six when its BNO055 model samples (LegsPose). An 8-byte aligned store is
one machine write on x86-64 and ARM64: a reader sees the old or the new value of a leg.
"""

import mmap
import os
import struct

from tools.geometry import kinematics as K

_FORMAT = "<6d"
SIZE = struct.calcsize(_FORMAT)
_LEG = struct.calcsize("<d")


def create(path, x_mm=(0.0,) * 6):
    """A new shared-legs file at `path` holding `x_mm`."""
    with open(path, "wb") as f:
        f.write(struct.pack(_FORMAT, *x_mm))


class SharedLegs:
    def __init__(self, path):
        self._fd = os.open(path, os.O_RDWR)
        self._map = mmap.mmap(self._fd, SIZE)

    def write(self, legs, x_mm):
        """Legs (1..6) and their extensions (mm)."""
        for leg, x in zip(legs, x_mm):
            struct.pack_into("<d", self._map, (leg - 1) * _LEG, float(x))

    def read(self):
        return list(struct.unpack_from(_FORMAT, self._map, 0))

    def close(self):
        self._map.close()
        os.close(self._fd)


class LegsWriter:
    """A world device: the motor board's actuators' extensions into the shared file, each
    step."""

    def __init__(self, shared, legs, actuators):
        self.shared = shared
        self.legs = tuple(legs)
        self.actuators = actuators

    def step(self, t0, t1):
        self.shared.write(self.legs, [a.x for a in self.actuators])
        return ()


class LegsPose:
    """pose_at(t) for TopPlate in real time: the as-built forward kinematics of the shared
    extensions (warm-started from the last pose)."""

    def __init__(self, build, shared):
        self.build = build
        self.shared = shared
        self._pose = K.HOME

    def __call__(self, t_s):
        pose, (_, _, ok) = self.build.forward(self.build.lengths(self.shared.read()), self._pose)
        if ok:
            self._pose = pose
        return self._pose
