"""A child process (a daemon, a simulated device) whose stdout lines a thread collects.

For the HIL tests and benchmarks that run the real `robotd` processes and wait for their JSON log
lines (`{"event": "listening", "pty": ...}`).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


class ChildProcess:
    def __init__(self, args: list[str], env: dict[str, str] | None = None, cwd: str | Path | None = None,
                 nice: int = 0) -> None:  # fmt: skip
        self.args = args
        self.p = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd,
            env={**os.environ, **(env or {})}, preexec_fn=(lambda: _nice(nice)) if nice else None,
        )  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        self.all: list[str] = []
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()

    def _pump(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.all.append(line)
            self.lines.put(line)

    def expect_json(self, pred: Callable[[dict[str, Any]], Any], timeout: float = 15.0) -> dict[str, Any]:
        """The next JSON object line for which `pred` is true; AssertionError with the tail if none comes."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=max(0.01, end - time.monotonic()))
            except queue.Empty:
                break
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            if isinstance(obj, dict) and pred(obj):
                return obj
        raise AssertionError(f"no matching line from {self.args[:4]} in {timeout} s; got:\n{''.join(self.all[-30:])}")

    def terminate(self, timeout: float = 5.0) -> int:
        """SIGTERM, then SIGKILL after `timeout`; the exit status."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
        try:
            return self.p.wait(timeout)
        finally:
            if self.p.poll() is None:
                self.p.kill()
                self.p.wait()
            self._t.join(timeout=2)
            if self.p.stdout is not None:
                self.p.stdout.close()


def _nice(n: int) -> None:
    with contextlib.suppress(OSError):
        os.nice(n)
