"""A progress bar on stderr that stays quiet when stderr is not a terminal."""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress(total, 'simulate') as p: p.advance(n)``."""

    def __init__(self, total: int, label: str, stream=None, enabled: bool = True) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and hasattr(self.stream, 'isatty') and self.stream.isatty()
        self._last = 0.0
        self._t0 = time.monotonic()

    def advance(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if self.enabled and (now - self._last > 0.1 or self.done >= self.total):
            self._last = now
            frac = min(self.done / self.total, 1.0)
            bar = '#' * int(30 * frac)
            self.stream.write(f'\r{self.label}: [{bar:<30}] {self.done}/{self.total} '
                              f'{now - self._t0:5.1f} s')
            self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self.stream.write('\n')
            self.stream.flush()
