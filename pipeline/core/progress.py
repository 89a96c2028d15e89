"""A progress line for long jobs: done/total, rate and ETA, on stderr.

On a terminal it redraws one line; in a log (CI, a child process of Blender) it prints a
line at most every few seconds, so the log stays readable.
"""

from __future__ import annotations

import sys
import time


def _clock(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):
        return "--:--"
    seconds = int(seconds)
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    def __init__(
        self,
        total: int,
        label: str = "",
        unit: str = "it",
        stream=None,
        initial: int = 0,
        min_interval: float | None = None,
    ):
        self.total = max(int(total), 0)
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.done = int(initial)
        self._start_done = self.done
        self._start = time.monotonic()
        self._last = 0.0
        tty = getattr(self.stream, "isatty", lambda: False)()
        self._tty = tty
        self._interval = min_interval if min_interval is not None else (0.2 if tty else 5.0)

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if now - self._last >= self._interval or self.done >= self.total:
            self._last = now
            self._drawn_at = self.done
            self._draw(now)

    def _draw(self, now: float, final: bool = False) -> None:
        elapsed = max(now - self._start, 1e-9)
        rate = (self.done - self._start_done) / elapsed
        remaining = (self.total - self.done) / rate if rate > 0 else float("inf")
        pct = 100.0 * self.done / self.total if self.total else 100.0
        text = (
            f"{self.label} {self.done}/{self.total} {self.unit} ({pct:5.1f}%) "
            f"{rate:,.1f} {self.unit}/s, elapsed {_clock(elapsed)}, ETA {_clock(remaining)}"
        )
        if self._tty:
            self.stream.write("\r" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if getattr(self, "_drawn_at", None) != self.done or self._tty:
            self._draw(time.monotonic(), final=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
