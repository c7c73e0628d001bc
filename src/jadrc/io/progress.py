"""Progress lines on stderr: one bar for every long-running command (tuning iterations, sweep
chunks).  On a terminal the line is redrawn in place; otherwise a line every ``every`` updates
and at the end.  Every update is also where a dropped Ctrl-C stops the command
(:func:`jadrc.io.interrupt.check`)."""

from __future__ import annotations

import sys
import time

from .interrupt import check


class Progress:
    """``update(done, total, text)`` after each unit of work; ``close(text)`` at the end."""

    def __init__(self, label: str, enabled: bool | str = True, *, every: int = 10,
                 width: int = 24):
        self.label, self.every, self.width = label, every, width
        self.enabled = bool(enabled)
        self.tty = self.enabled and (enabled == "always" or sys.stderr.isatty())
        self.t0 = time.perf_counter()
        self._open = False  # a redrawn line awaits its newline

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def update(self, done: int, total: int, text: str = "", *, eta: bool = False):
        check()  # a Ctrl-C that Python dropped (jadrc.io.interrupt) stops here, bar or not
        if not self.enabled:
            return
        frac = min(1.0, done / max(total, 1))
        full = int(self.width * frac)
        bar = "#" * full + "-" * (self.width - full)
        left = ""
        if eta and done:
            left = f", {self.elapsed / done * (total - done):.1f} s left"
        msg = (f"{self.label} [{bar}] {done}/{total} {text}".rstrip()
               + f" ({self.elapsed:.1f} s{left})")
        if self.tty:
            print("\r" + msg + "   ", end="", file=sys.stderr, flush=True)
            self._open = done < total
            if not self._open:
                print(file=sys.stderr, flush=True)
        elif done % self.every == 0 or done >= total:
            print(msg, file=sys.stderr, flush=True)

    def close(self, text: str | None = None):
        if self.tty:
            if self._open:
                print(file=sys.stderr, flush=True)
            self._open = False
        elif self.enabled and text is not None:
            print(f"{self.label} {text} ({self.elapsed:.1f} s)", file=sys.stderr, flush=True)
