"""Processes the tests start: ``rimless serve`` in a child process, an exported controller
compiled and run on its recorded states."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

PY = sys.executable


class Server:
    """``rimless serve`` in a child process; ``stop()`` sends a signal and returns the status."""

    def __init__(self, tmp: Path, *args: str) -> None:
        self.log = tmp / f"server-{time.monotonic_ns()}.log"
        self._err = self.log.open("w")
        self.proc = subprocess.Popen([PY, "-m", "rimless.cli", "serve", "--port", "0", *args],
                                     stdout=subprocess.DEVNULL, stderr=self._err)
        deadline = time.monotonic() + 60
        while True:
            m = re.search(r"listening on tcp://127\.0\.0\.1:(\d+)", self.stderr)
            if m:
                self.port = int(m.group(1))
                self.url = f"tcp://127.0.0.1:{self.port}"
                return
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(f"server did not start: {self.stderr}")
            time.sleep(0.05)

    @property
    def stderr(self) -> str:
        return self.log.read_text()

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(15)
        finally:
            self.kill()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self._err.close()


def run_export(out: Path, name: str) -> np.ndarray:
    """Compile the export in ``out`` (``rimless_NAME.c`` and its example) and run it on its
    ``states.txt``: the printed rows [t, u, du, ...]."""
    cc = shutil.which("cc") or shutil.which("gcc")
    exe = out / "example"
    subprocess.run([cc, "-std=c99", "-O2", "-o", str(exe), str(out / "example_main.c"),
                    str(out / f"rimless_{name}.c"), "-lm"], check=True, capture_output=True)
    printed = subprocess.run([str(exe), str(out / "states.txt")], check=True,
                             capture_output=True, text=True).stdout
    return np.array([[float(v) for v in line.split()] for line in printed.splitlines()])
