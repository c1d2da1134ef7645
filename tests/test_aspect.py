"""An open mouth in the driver's opening over width, between two people (clone._aspect)."""

from __future__ import annotations

import numpy as np
import pytest

from aamclone.clone import MouthAspect
from aamclone.clone._aspect import MOUTH_ASPECT
from aamclone.landmarks import (
    ibug68_reference,
    interocular_distance,
    mouth_opening,
    mouth_width,
)

MEAN = ibug68_reference()["points"]
UPPER, LOWER = [61, 62, 63], [67, 66, 65]


def _opened(points: np.ndarray, gap: float) -> np.ndarray:
    """``points`` with the inner lips (and the lower lip below them) parted by ``gap``
    inter-ocular distances more, the lower lip down."""
    out = np.array(points, dtype=np.float64)
    iod = interocular_distance(out)
    out[[*LOWER, 56, 57, 58], 1] += gap * iod
    return out


def _widened(points: np.ndarray, factor: float) -> np.ndarray:
    """``points`` with the mouth ``factor`` times as wide about its middle (x only)."""
    out = np.array(points, dtype=np.float64)
    c = 0.5 * (out[48, 0] + out[54, 0])
    out[48:68, 0] = c + factor * (out[48:68, 0] - c)
    return out


def _aspect(source_open: float, weight: float = 1.0) -> tuple[MouthAspect, np.ndarray]:
    """A source of one component (its mouth opening by one IOD) and that component's
    parameter for ``source_open`` IODs of opening."""
    comps = (_opened(MEAN, 1.0) - MEAN).reshape(1, -1)
    aspect = MouthAspect.of(MEAN, comps, np.zeros(1), weight)
    assert aspect is not None
    return aspect, np.array([source_open])


def test_a_wide_mouth_opened_as_far_takes_the_drivers_round_shape():
    """The driver opens its mouth wide; onto a face whose mouth is 1.15 times as wide, opened
    as far, the mapped mouth is that much flatter: its width goes to the driver's opening over
    width, along the corners' line about their middle, the opening (to the inner lips' slant)
    and all else as mapped."""
    aspect, p = _aspect(0.3)
    driver = _opened(MEAN, 0.3)
    mapped = _widened(_opened(MEAN, 0.3), 1.15)
    assert mouth_opening(mapped) > MOUTH_ASPECT[1]
    out = aspect.apply(mapped, p)
    ratio = mouth_opening(driver) / mouth_width(driver)
    assert mouth_opening(out) / mouth_width(out) == pytest.approx(ratio, rel=1e-4)
    assert mouth_opening(out) == pytest.approx(mouth_opening(mapped), rel=1e-4)
    moved = out - mapped
    along = (mapped[54] - mapped[48]) / np.linalg.norm(mapped[54] - mapped[48])
    np.testing.assert_allclose(moved @ np.array([-along[1], along[0]]), 0, atol=1e-9)
    assert not moved[:48].any()
    assert moved[48] @ along > 0 > moved[54] @ along  # the corners drawn in


def test_the_change_is_held_to_a_share_of_the_mapped_width_and_never_widens():
    """Narrowed by at most a share of the mapped width; a mouth the driver opens flatter than
    the mapped one (a smile's width is its person's own) is left as mapped."""
    aspect, p = _aspect(0.3)
    mapped = _widened(_opened(MEAN, 0.3), 2.0)
    out = aspect.apply(mapped, p)
    assert mouth_width(out) == pytest.approx((1 - MOUTH_ASPECT[2]) * mouth_width(mapped),
                                             rel=1e-4)
    narrower = _widened(_opened(MEAN, 0.3), 0.8)
    assert aspect.apply(narrower, p) is narrower


def test_a_mouth_that_hardly_parts_keeps_its_mapped_width_and_the_ramp_between():
    """Under the first opening nothing changes (a smile's width is the mapping's); between the
    two the width goes over in proportion; at weight 0 there is no transfer at all."""
    lo, hi, _ = MOUTH_ASPECT
    base = mouth_opening(MEAN)
    for gap, share in ((lo - base - 0.01, 0.0), ((lo + hi) / 2 - base, 0.5)):
        aspect, p = _aspect(gap)
        driver = _opened(MEAN, gap)
        mapped = _widened(_opened(MEAN, gap), 1.1)
        out = aspect.apply(mapped, p)
        if share == 0.0:
            assert out is mapped
            continue
        full = mouth_opening(mapped) * mouth_width(driver) / mouth_opening(driver)
        want = mouth_width(mapped) + share * (full - mouth_width(mapped))
        assert mouth_width(out) == pytest.approx(want, rel=1e-4)
    assert MouthAspect.of(MEAN, np.zeros((1, 136)), np.zeros(1), 0.0) is None
