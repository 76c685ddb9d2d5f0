"""An emulated ESP32 with MicroPython on a serial line: what `mpremote` and `monitor` talk to.

    python -m host_emulator.serial_board --flash DIR [--port-file F] [--tcp-port N]
                                         [--start-mm 0,0] [--mp-version 1.24.1] ...

The board's flash is the directory DIR (empty: a board with only MicroPython on it). Its
serial line is a TCP server on 127.0.0.1, reached with the pyserial URL
`socket://127.0.0.1:PORT` (written to --port-file once it listens), one client at a time (a
second one is closed at once, as an exclusively opened tty refuses a second program). It
speaks what MicroPython's REPL speaks on an ESP32's UART, enough for the real `mpremote`:

- friendly REPL (`>>> `, one-line statements), Ctrl-A raw REPL, Ctrl-B back, Ctrl-C,
  Ctrl-D soft reboot (`MPY: soft reboot`; main.py runs again in the friendly REPL only);
- raw REPL (`raw REPL; CTRL-B to exit`, code + Ctrl-D -> `OK`, stdout, `\\x04`, traceback,
  `\\x04`, `>`) and raw-paste mode (`\\x05A\\x01` -> `R\\x01`, window flow control);
- code runs in CPython in a namespace shaped like MicroPython's: `os` (ilistdir, stat
  tuples, listdir, mkdir, remove, rename, rmdir, getcwd, chdir, uname, statvfs) and `open`
  rooted in the flash directory (no path leaves it), `sys`, `machine` (reset, soft_reset,
  WDT with the ESP32's reconfigure semantics), `time`, `gc`, hashlib, binascii, ...;
  errors print as MicroPython prints them (`OSError: [Errno 2] ENOENT`);
- power-on and `machine.reset()` (mpremote `reset`) boot `main.py` from the flash with the
  emulator's machine/network/umqtt modules and the actuator models (the same emulated
  hardware as host_emulator.run), real time; its console output goes out on the line;
  Ctrl-C on the line interrupts it (KeyboardInterrupt), as the UART's interrupt character
  does on the board, so mpremote can take over;
- the watchdog survives a soft reboot as on the ESP32 (esp_task_wdt is never removed): a
  firmware that armed `machine.WDT` resets the board in the REPL once it is not fed;
- a hard reset drops the UART input, closes the board's MQTT connections without DISCONNECT
  (the broker sends their wills), prints a ROM boot line and waits `--boot-ms` before
  main.py, as the ESP32's boot loader does.

Fault injection for tests: `--unplug-after-writes N` pulls the plug (the process dies at once,
the line closes, what is on the flash stays) when the N-th file is opened for writing.

The firmware runs in the main thread; the line is served by one I/O thread.
"""

import argparse
import os
import pathlib
import signal
import sys

from host_emulator import clock, network, runtime
from host_emulator.serial.line import Console, Line
from host_emulator.serial.process import SerialBoardProcess
from host_emulator.serial.board import SerialBoard
from host_emulator.serial.resets import PowerOff

__all__ = ["SerialBoard", "SerialBoardProcess", "main"]


def _power_off(signum, frame):
    raise PowerOff()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--flash", required=True, help="the board's flash (a directory; made if missing)"
    )
    ap.add_argument("--port-file", help="write the pyserial URL here once listening")
    ap.add_argument("--tcp-port", type=int, default=0, help="TCP port on 127.0.0.1 (0: a free one)")
    ap.add_argument("--name", default="esp32", help="the board's name in emulator messages")
    ap.add_argument("--mp-version", default="1.24.1", help="MicroPython release it reports")
    ap.add_argument("--boot-ms", type=int, default=700, help="ROM boot time before main.py")
    ap.add_argument("--start-mm", default="0,0", help="actuator positions at power-up, mm")
    ap.add_argument("--v-max", type=float, default=112.0, help="actuator speed at 90 %% duty")
    ap.add_argument("--lag-ms", type=float, default=30.0, help="actuator speed lag")
    ap.add_argument(
        "--sea",
        default="sine",
        choices=["sine", "irregular", "still"],
        help="IMU board: the boat's motion",
    )
    ap.add_argument("--wifi-ssid", help="the emulated access point's SSID (default: any)")
    ap.add_argument("--wifi-password", help="its key (default: any)")
    ap.add_argument(
        "--unplug-after-writes",
        type=int,
        default=0,
        help="tests: pull the plug when the N-th file is opened for writing",
    )
    args = ap.parse_args(argv)

    flash = pathlib.Path(args.flash)
    flash.mkdir(parents=True, exist_ok=True)
    runtime.install(clock.RealClock())
    if args.wifi_ssid is not None:
        network.environment.ssid = args.wifi_ssid
    if args.wifi_password is not None:
        network.environment.password = args.wifi_password

    line = Line(port=args.tcp_port)
    b = SerialBoard(flash, line, args)
    signal.signal(signal.SIGINT, b._on_sigint)
    signal.signal(signal.SIGTERM, _power_off)
    sys.stdout = Console(line)
    line.start()
    if args.port_file:
        tmp = args.port_file + ".tmp"
        with open(tmp, "w") as f:
            f.write(line.url + "\n")
        os.replace(tmp, args.port_file)
    sys.__stderr__.write("serial_board: %s on %s, flash %s\n" % (args.name, line.url, flash))
    sys.__stderr__.flush()
    try:
        b.run()
    except PowerOff:
        return 0
    finally:
        try:
            with b.hw.active():
                b.hw.hard_reset()  # power off: drives off
        except Exception:
            pass
        b.drop_links()
        line.unplug()


if __name__ == "__main__":
    sys.exit(main())
