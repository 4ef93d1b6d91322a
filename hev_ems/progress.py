"""A small progress bar for long runs (stderr; redraws in place on a terminal)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Progress of ``total`` items: ``update()`` after each, ``close()`` at the end.

    On a terminal the bar redraws in place; otherwise it prints a line every 10 %. The time
    left is estimated from the rate since the first item: what comes before it (a start-up, a
    discovery) says nothing about the rest.
    """

    def __init__(
        self, total: int, label: str, stream: TextIO | None = None, enabled: bool = True
    ) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.done = 0
        self.started = time.perf_counter()
        self._last_decile = -1
        self._first: tuple[int, float] | None = None  # (done, time) at the first update
        self._tty = bool(getattr(self.stream, 'isatty', lambda: False)())

    def update(self, n: int = 1, note: str = '') -> None:
        """Count ``n`` more items done."""
        self.done = min(self.done + n, self.total)
        if not self.enabled:
            return
        frac = self.done / self.total
        now = time.perf_counter()
        elapsed = now - self.started
        if self._first is None:
            self._first = (self.done, now)
        first_done, first_s = self._first
        if self.done > first_done:
            left = _span((now - first_s) / (self.done - first_done) * (self.total - self.done))
        elif self.done >= self.total:
            left = _span(0.0)
        else:  # one item so far: a guess from it, unless many follow
            left = _span(elapsed / frac - elapsed) if self.total < 10 else '    ? s'
        width = 30
        bar = '#' * int(frac * width) + '-' * (width - int(frac * width))
        text = (
            f'{self.label} [{bar}] {self.done}/{self.total} {100 * frac:3.0f}% '
            f'{_span(elapsed)} elapsed, {left} left {note}'
        )
        if self._tty:
            self.stream.write('\r' + text[:160])
            self.stream.flush()
        elif int(frac * 10) > self._last_decile:
            self._last_decile = int(frac * 10)
            self.stream.write(text.rstrip() + '\n')
            self.stream.flush()

    def close(self) -> None:
        """End the bar's line."""
        if self.enabled and self._tty:
            self.stream.write('\n')
            self.stream.flush()


def count(n: int, noun: str) -> str:
    """'1 case', '2 cases'."""
    return f'{n} {noun}' if n == 1 else f'{n} {noun}s'


def duration(seconds: float) -> str:
    """A duration as a person reads it: '0.4 s', '42 s', '3.5 min', '2.1 h', '116 days'."""
    if seconds < 10.0:
        return f'{seconds:.1f} s'
    if seconds < 60.0:
        return f'{seconds:.0f} s'
    if seconds < 3600.0:
        return f'{seconds / 60.0:.1f} min'
    if seconds < 86400.0:
        return f'{seconds / 3600.0:.1f} h'
    days = seconds / 86400.0
    return f'{days:.1f} days' if days < 10.0 else f'{days:.0f} days'


def _span(seconds: float) -> str:
    """A bar's time: seconds up to 100 s ('  9.5 s'), then as :func:`duration` ('3.5 min')."""
    return f'{seconds:5.1f} s' if seconds < 100.0 else f'{duration(seconds):>7}'
