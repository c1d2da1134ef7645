"""Shared benchmark helpers: timing with medians, table printing, data location."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def clip_frames(name: str, indices) -> list[np.ndarray]:
    """RGB frames of ``videos/<name>.mp4`` at the sorted distinct ``indices``."""
    from aamclone.video import read_frames

    want = sorted({int(i) for i in indices})
    return [f.image for f in read_frames(DATA / "videos" / f"{name}.mp4", want)]


def median_ms(fn: Callable[[], object], repeat: int = 200, warmup: int = 5) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``repeat`` calls (after a warm-up)."""
    for _ in range(warmup):
        fn()
    times = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e3)


def print_table(title: str, header: list[str], rows: list[list[object]]) -> None:
    """Print a plain-text table."""
    cells = [header] + [[f"{c:.4g}" if isinstance(c, float) else str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    print(f"\n{title}")
    line = "  ".join("-" * w for w in widths)
    print(line)
    for j, r in enumerate(cells):
        pairs = enumerate(zip(r, widths, strict=True))
        print("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in pairs))
        if j == 0:
            print(line)
    print(line)


def live_models(source: str, targets: list[str]):
    """The live benchmarks' models, built from the shared clips: ``(source model, [(name,
    target model)])`` on the source's frame."""
    import warnings

    from aamclone.training import build_from_media

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, _, _ = build_from_media(DATA / "videos" / source)
        return model, [(Path(t).stem, build_from_media(DATA / "videos" / t,
                                                       frame=model.frame)[0]) for t in targets]
