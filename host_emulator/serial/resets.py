"""What ends a run of the emulated VM: a hard reset, a soft reboot, the power going off."""


class HardReset(BaseException):
    """The chip resets: ROM boot, main.py. `cause` is the ESP32's reset reason text."""

    def __init__(self, cause="SW_CPU_RESET"):
        super().__init__(cause)
        self.cause = cause


class SoftReboot(BaseException):
    """Ctrl-D / machine.soft_reset(): the VM restarts, the hardware (and WDT) stay."""


class PowerOff(BaseException):
    """SIGTERM: the emulator process ends (drives off)."""
