"""A small progress bar on stderr (no dependency), shown only when stderr is a terminal."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


class Progress:
    """Progress of ``total`` steps (None if unknown), redrawn at most 10 times a second."""

    def __init__(self, total: int | None, label: str, enabled: bool | None = None) -> None:
        self.total = total
        self.label = label
        self.count = 0
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._start = time.perf_counter()
        self._last = 0.0
        self._note = ""

    def update(self, n: int = 1, note: str = "") -> None:
        self.count += n
        self._note = note
        now = time.perf_counter()
        if self.enabled and (now - self._last > 0.1 or self.count == self.total):
            self._last = now
            self._draw(note)

    def _draw(self, note: str) -> None:
        elapsed = time.perf_counter() - self._start
        rate = self.count / elapsed if elapsed > 0 else 0.0
        if self.total:
            frac = min(self.count / self.total, 1.0)
            bar = "#" * int(frac * 30)
            eta = (self.total - self.count) / rate if rate > 0 else 0.0
            text = (
                f"\r{self.label} [{bar:<30}] {self.count}/{self.total} "
                f"{rate:.1f}/s eta {eta:.0f}s {note}"
            )
        else:
            text = f"\r{self.label} {self.count} {rate:.1f}/s {note}"
        sys.stderr.write(text[:120].ljust(100))
        sys.stderr.flush()

    def step(self, count: int, total: int | None) -> None:
        """Callback form ``(count, total)``, e.g. ``build_from_media(on_frame=bar.step)``."""
        self.total = total
        self.update()

    def close(self) -> None:
        if self.enabled:
            self._draw(self._note)
            sys.stderr.write("\n")
            sys.stderr.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def progress(items: Iterable[T], total: int | None, label: str) -> Iterator[T]:
    """Iterate over ``items`` with a progress bar."""
    with Progress(total, label) as bar:
        for item in items:
            yield item
            bar.update()
