"""The serial board as a subprocess (`python -m host_emulator.serial_board`), for tests and
trials."""

import os
import pathlib
import subprocess
import sys
import time as _host_time


class SerialBoardProcess:
    """`python -m host_emulator.serial_board` as a subprocess, for tests and trials: a board on
    the bench. `unplug()` kills it (cable and power gone; the flash stays), `plug()` starts it
    again on the same flash and the same TCP port, so the same URL reaches it."""

    def __init__(self, flash, name="board", extra_args=(), python=None):
        self.flash = pathlib.Path(flash)
        self.name = name
        self.extra_args = list(extra_args)
        self.python = python or sys.executable
        self.tcp_port = 0
        self.url = None
        self.proc = None
        self.port_file = self.flash.parent / (self.flash.name + ".port")
        self.log_path = self.flash.parent / (self.flash.name + ".log")

    def plug(self, extra_args=None, timeout=15.0):
        if extra_args is not None:
            self.extra_args = list(extra_args)
        self.port_file.unlink(missing_ok=True)
        repo = str(pathlib.Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        args = [
            self.python,
            "-m",
            "host_emulator.serial_board",
            "--flash",
            str(self.flash),
            "--port-file",
            str(self.port_file),
            "--tcp-port",
            str(self.tcp_port),
            "--name",
            self.name,
        ] + self.extra_args
        log = open(self.log_path, "ab")
        try:
            self.proc = subprocess.Popen(
                args,
                cwd=repo,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        finally:
            log.close()
        deadline = _host_time.monotonic() + timeout
        while not self.port_file.exists():
            if self.proc.poll() is not None or _host_time.monotonic() > deadline:
                raise RuntimeError("serial board %s did not start:\n%s" % (self.name, self.log()))
            _host_time.sleep(0.02)
        self.url = self.port_file.read_text().strip()
        self.tcp_port = int(self.url.rsplit(":", 1)[1])
        return self.url

    start = plug

    def alive(self):
        return self.proc is not None and self.proc.poll() is None

    def unplug(self):
        if self.alive():
            self.proc.kill()
        if self.proc is not None:
            self.proc.wait(timeout=10)

    def stop(self, timeout=5.0):
        if self.alive():
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout)
            except Exception:
                self.proc.kill()
                self.proc.wait(timeout=10)

    def wait_exit(self, timeout):
        return self.proc.wait(timeout=timeout)

    def log(self):
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
