"""An emulated ESP32 with MicroPython on a serial line (host_emulator/serial_board.py runs it):

- line.py: the UART as a TCP server (pyserial's socket://) and the board's console on it;
- flash.py: the flash filesystem in a host directory, and the `os` module over it;
- vm.py: the VM's environment: MicroPython's sys, time, gc, machine, import, error text;
- resets.py: what ends a run of the VM (hard reset, soft reboot, power off);
- repl.py: the REPL's protocol: friendly and raw REPL, raw-paste (what mpremote speaks);
- board.py: the board: boot, main.py, soft reboot and hard reset, the watchdog, Ctrl-C;
- process.py: the board as a subprocess, for tests and trials.
"""
