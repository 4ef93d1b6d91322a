"""A small progress bar for long runs (stderr; redraws in place on a terminal)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Progress of ``total`` items: ``update()`` after each, ``close()`` at the end.

    On a terminal the bar redraws in place; otherwise it prints a line every 10 %.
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
        self._tty = bool(getattr(self.stream, 'isatty', lambda: False)())

    def update(self, n: int = 1, note: str = '') -> None:
        """Count ``n`` more items done."""
        self.done = min(self.done + n, self.total)
        if not self.enabled:
            return
        frac = self.done / self.total
        elapsed = time.perf_counter() - self.started
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        width = 30
        bar = '#' * int(frac * width) + '-' * (width - int(frac * width))
        text = (
            f'{self.label} [{bar}] {self.done}/{self.total} {100 * frac:3.0f}% '
            f'{elapsed:5.1f} s elapsed, {eta:5.1f} s left {note}'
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
