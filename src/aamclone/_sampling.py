"""Farthest-point sampling: a few items that together cover a set's spread."""

from __future__ import annotations

import numpy as np


def farthest_point_sample(x: np.ndarray, n: int, start: int, positions: np.ndarray | None = None,
                          min_gap: float = 0, distinct: bool = True) -> list[int]:
    """Up to ``n`` rows of ``x`` (items, features), each the farthest from those taken before.

    Starts from row ``start``. With ``positions`` (e.g. frame numbers), no item within
    ``min_gap`` of a taken one's position is taken. ``distinct``: stop rather than take an item
    identical to a taken one. Returns row indices in the order taken.

    Examples
    --------
    >>> import numpy as np
    >>> farthest_point_sample(np.array([[0.0], [1.0], [10.0], [11.0]]), 3, start=0)
    [0, 3, 1]
    """
    x = np.asarray(x, dtype=np.float64)
    pos = np.arange(len(x)) if positions is None else np.asarray(positions)
    chosen = [int(start)]
    dist = np.linalg.norm(x - x[start], axis=1)
    while len(chosen) < min(n, len(x)):
        blocked = np.zeros(len(x), bool)
        for c in chosen:
            blocked |= np.abs(pos - pos[c]) < min_gap
        cand = np.where(blocked, -1.0, dist)
        nxt = int(np.argmax(cand))
        if cand[nxt] < 0 or (distinct and cand[nxt] == 0):
            break
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(x - x[nxt], axis=1))
    return chosen
