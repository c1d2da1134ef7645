"""The upper lip's hold below the nose between two people (clone._philtrum)."""

from __future__ import annotations

import numpy as np
import pytest

from aamclone.clone import PhiltrumHold, philtrum_height
from aamclone.landmarks import ibug68_reference, mouth_opening, mouth_width

MEAN = ibug68_reference()["points"]
LIP_TOP = [50, 51, 52]


def _lift(points: np.ndarray, amount: float) -> np.ndarray:
    """``points`` with the upper lip's top raised by ``amount`` (y up)."""
    out = np.array(points, dtype=np.float64)
    out[LIP_TOP, 1] -= amount
    return out


def _hold(target_base: np.ndarray) -> PhiltrumHold:
    # One source component: the upper lip's top up by one unit.
    comps = (_lift(MEAN, 1.0) - MEAN).reshape(1, -1)
    hold = PhiltrumHold.of(MEAN, comps, np.zeros(1), target_base, 1.0)
    assert hold is not None
    return hold


def test_a_lift_onto_a_shorter_philtrum_keeps_the_targets_proportion():
    """The driver lifts its lip by 30% of its gap; onto a face with half its gap the same
    lift (the mapped shape) would leave 40% of the target's gap: held at 70%, the mouth moved
    down rigidly (its opening and width as mapped) with the chin, nothing above it moved."""
    gap = philtrum_height(MEAN)
    target = np.array(MEAN)
    target[list(range(48, 68)), 1] -= 0.5 * gap  # the mouth raised: half the gap
    target_gap = philtrum_height(target)
    assert target_gap == pytest.approx(0.5 * gap)
    hold = _hold(target)
    lift = 0.3 * gap
    assert hold.source_gap(np.array([lift])) == pytest.approx(0.7 * gap)
    mapped = _lift(target, lift)
    held = hold.apply(mapped, np.array([lift]))
    assert philtrum_height(held) == pytest.approx(0.7 * target_gap)
    moved = held - mapped
    assert np.all(moved[:, 0] == 0)
    assert moved[8, 1] == pytest.approx(moved[51, 1]) and moved[8, 1] > 0  # the chin with it
    assert moved[:5].sum() == 0 and moved[12:48].sum() == 0  # the eyes, brows, nose stay
    assert mouth_opening(held) == pytest.approx(mouth_opening(mapped))
    assert mouth_width(held) == pytest.approx(mouth_width(mapped))


def test_a_lip_that_keeps_its_proportion_or_comes_down_is_left_as_mapped():
    gap = philtrum_height(MEAN)
    hold = _hold(MEAN)
    for lift in (0.3 * gap, 0.0, -0.2 * gap):  # same proportion as the source, or lower
        mapped = _lift(MEAN, lift)
        assert hold.apply(mapped, np.array([lift])) is mapped
    # A lift the source does not make: the mapped lip nearer the nose than the source's.
    mapped = _lift(MEAN, 0.3 * gap)
    assert philtrum_height(hold.apply(mapped, np.array([0.1 * gap]))) == pytest.approx(0.9 * gap)


def test_no_hold_without_a_gap_or_a_weight():
    comps = np.zeros((1, 136))
    flat = np.array(MEAN)
    flat[LIP_TOP, 1] = flat[[32, 33, 34], 1].mean()  # no gap at all
    assert PhiltrumHold.of(MEAN, comps, np.zeros(1), flat, 1.0) is None
    assert PhiltrumHold.of(MEAN, comps, np.zeros(1), MEAN, 0.0) is None
