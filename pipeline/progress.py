"""Stage logs: one line when a stage starts and ends, progress with a rate and an ETA between."""
from __future__ import annotations

import sys
import time
from pathlib import Path


class Logger:
    """Writes `[stage] message` to stderr and, with a time stamp, to the artifact's `stage.log`."""

    def __init__(self, stage: str, logfile: Path | None = None):
        self.stage = stage
        self.logfile = logfile

    def __call__(self, message: str) -> None:
        print(f"[{self.stage}] {message}", file=sys.stderr, flush=True)
        self.to_file(message)

    def to_file(self, message: str) -> None:
        """Only into stage.log (a traceback: the terminal gets the one-line error)."""
        if self.logfile:
            with open(self.logfile, "a") as f:
                f.write(f"{time.strftime('%H:%M:%S')} {message}\n")

    def progress(self, total: int, unit: str = "items", every_s: float = 2.0) -> "Progress":
        return Progress(self, total, unit, every_s)


class Progress:
    def __init__(self, log: Logger, total: int, unit: str, every_s: float):
        self.log, self.total, self.unit, self.every_s = log, total, unit, every_s
        self.done = 0
        self.skipped = 0
        self.start = time.perf_counter()
        self.last_print = self.start

    def skip(self, n: int) -> None:
        """Count work found already done (resumed shards); it does not enter the rate."""
        self.skipped += n
        self.done += n

    def advance(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self.last_print >= self.every_s or self.done >= self.total:
            self.last_print = now
            self.log(self.line(now))

    def line(self, now: float) -> str:
        elapsed = max(now - self.start, 1e-9)
        rate = (self.done - self.skipped) / elapsed
        left = self.total - self.done
        eta = f", ETA {left / rate:.0f} s" if rate > 0 and left > 0 else ""
        return f"{self.done}/{self.total} {self.unit} ({rate:.1f} {self.unit}/s{eta})"
