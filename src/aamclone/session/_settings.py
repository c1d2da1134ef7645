"""The options of a cloning session, each named, typed, defaulted, bounded and documented once.

:class:`CloneSettings` is what every front end (the Python API, the command line, a batch job's
row, the live page) fills in and what :class:`~aamclone.session.CloneSession` takes: the
mapping's options (:meth:`CloneSettings.mapping_options` hands them to
:meth:`~aamclone.clone.Mapping.between`), how the targets follow the head, and how they are
drawn. How a session computes (its threads, its tracking process) is not a setting: the output
is the same either way.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

from ..clone import GAIN_REGIONS_68, METHODS
from ..render import RENDERERS

__all__ = ["BACKGROUNDS", "GAIN_RANGE", "POSE_SMOOTHING", "CloneSettings"]

#: Cut-off at rest (Hz) of the One-Euro filter on the head pose the targets follow. The
#: tracked pose jitters from frame to frame (the landmarker's points are whole pixels), and a
#: target that follows it shakes, with the background bent around it. Measured on the
#: self-reenactment of lp_d19 (lp_d6), the frame-to-frame flicker of the clone's face (median
#: absolute second difference, grey levels): 2.51 (7.46) unsmoothed, 2.09 (6.78) smoothed; the
#: real frames' 0.74 (6.83). SSIM in the face over the 11 clips: mean 0.8693 -> 0.8696 (lp_d19
#: 0.842 -> 0.837, lp_d6 0.844 -> 0.847).
POSE_SMOOTHING = 1.0

#: Where the person is drawn (see :class:`~aamclone.render.TargetScene`): over a background
#: that stays still, or with the whole frame warped.
BACKGROUNDS = ("still", "warp")

#: The range of every gain (global, per region, appearance).
GAIN_RANGE = (0.0, 5.0)


def _option(default: Any, kind: str, *, choices: tuple = (), bounds: tuple | None = None,
            optional: bool = False, none_as: float | None = None, off_at: float | None = None,
            mapping: bool = False, live: bool = False) -> Any:
    """A :class:`CloneSettings` field: its default and how its values are checked.

    ``kind`` is "choice" (one of ``choices``), "bool", "number" (a float within ``bounds``,
    ``(low, high)``: a closed range, or above ``low`` for a ``high`` of None) or "gains"
    (region, one of ``choices``, -> gain in :data:`GAIN_RANGE`). ``optional``: None is
    allowed; ``none_as``: None stands for this number; ``off_at``: a number at or below this
    is None. ``mapping``: an option of :meth:`~aamclone.clone.Mapping.between`, by the same
    name; ``live``: one that :meth:`CloneSession.update` changes while a session runs.
    """
    return field(default=default, metadata={
        "kind": kind, "choices": choices, "bounds": bounds, "optional": optional,
        "none_as": none_as, "off_at": off_at, "mapping": mapping, "live": live})


@dataclass(frozen=True)
class CloneSettings:
    """Every per-session cloning option: what a clone looks like, given its models.

    Each option is checked as the settings are made (:class:`ValueError` naming the option and
    the value); numbers are stored as floats, ``k`` at or below 0 as None (no clamping) and
    ``head_motion`` None as 0 (a still head). A running session changes the mapping's options
    and ``head_motion`` (:meth:`CloneSession.update`, :meth:`names` ``(live=True)``); the
    others are fixed for a session.

    Attributes
    ----------
    method : {"substitute", "map", "map-residual"}, default "map-residual"
        The mapping (paper Figure 4 A, B, C; see :mod:`aamclone.clone`).
    k : float > 0 or None, default 3.0
        Hold mapped parameters within ``±k σ`` of the target's data (the command line's
        ``--clamp``; 0 or None: no limit; see :meth:`~aamclone.clone.Mapping.between`).
    ellipsoid : bool, default False
        Limit the Mahalanobis distance to ``k`` instead of each parameter to its box.
    residual_weight : float in [0, 1], default 1.0
        Weight of Eq. 4's shape residuals in ``"map-residual"``.
    appearance_residual : float in [0, 1] or None, default None
        Weight of the appearance the target's vectors cannot express (None: chosen by how
        surely the two are one person, for ``"map-residual"``).
    gain : float in [0, 5], default 1.0
        Expression gain on the whole shape (> 1 exaggerates, < 1 attenuates).
    region_gains : dict of str to float in [0, 5], or None, default None
        Extra gains by region (``jaw``, ``brows``, ``nose``, ``eyes``, ``mouth``; 68 points).
    appearance_gain : float in [0, 5], default 1.0
        Gain on the mapped appearance parameters.
    head_motion : float in [0, 1], default 1.0
        How much of the source's head motion the targets follow (1 fully, 0 a still head).
    renderer : {"texture", "aam"}, default "texture"
        How the faces are drawn (:data:`~aamclone.render.RENDERERS`).
    appearance_detail : float >= 0, default 1.0
        Texture renderer: weight of the appearance model's change added to the real pixels.
    background : {"still", "warp"}, default "still"
        The person moves over a still background, or the whole frame is warped.
    pose_smoothing : float > 0 or None, default :data:`POSE_SMOOTHING`
        One-Euro cut-off at rest (Hz) of the head pose the targets follow (None: as tracked).

    Examples
    --------
    >>> s = CloneSettings(gain=1.5, k=0)
    >>> s.k is None, s.replace(method="map").method
    (True, 'map')
    >>> CloneSettings(gain=7)
    Traceback (most recent call last):
    ...
    ValueError: gain must be in [0, 5], got 7
    """

    method: str = _option("map-residual", "choice", choices=METHODS, mapping=True, live=True)
    k: float | None = _option(3.0, "number", bounds=(0.0, None), optional=True, off_at=0.0,
                              mapping=True, live=True)
    ellipsoid: bool = _option(False, "bool", mapping=True, live=True)
    residual_weight: float = _option(1.0, "number", bounds=(0.0, 1.0), mapping=True, live=True)
    appearance_residual: float | None = _option(None, "number", bounds=(0.0, 1.0),
                                                optional=True, mapping=True, live=True)
    gain: float = _option(1.0, "number", bounds=GAIN_RANGE, mapping=True, live=True)
    region_gains: dict[str, float] | None = _option(
        None, "gains", choices=tuple(GAIN_REGIONS_68), optional=True, mapping=True, live=True)
    appearance_gain: float = _option(1.0, "number", bounds=GAIN_RANGE, mapping=True, live=True)
    head_motion: float | None = _option(1.0, "number", bounds=(0.0, 1.0), none_as=0.0,
                                        live=True)
    renderer: str = _option(next(iter(RENDERERS)), "choice", choices=tuple(RENDERERS))
    appearance_detail: float = _option(1.0, "number", bounds=(0.0, math.inf))
    background: str = _option(BACKGROUNDS[0], "choice", choices=BACKGROUNDS)
    pose_smoothing: float | None = _option(POSE_SMOOTHING, "number", bounds=(0.0, None),
                                           optional=True)

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _checked(f, getattr(self, f.name)))

    def __hash__(self) -> int:  # region_gains is a dict: hashed by its sorted items
        return hash(tuple(tuple(sorted(v.items())) if isinstance(v, dict) else v
                          for v in self.as_dict().values()))

    @classmethod
    def names(cls, *, mapping: bool = False, live: bool = False) -> tuple[str, ...]:
        """The options' names, in order: all, or only the mapping's (``mapping``) or only
        those a running session changes (``live``)."""
        return tuple(f.name for f in fields(cls)
                     if (not mapping or f.metadata["mapping"]) and (not live or f.metadata["live"]))

    def replace(self, **changes: Any) -> CloneSettings:
        """These settings with ``changes``, checked (``ValueError`` for an unknown name or a
        bad value)."""
        unknown = set(changes) - set(self.names())
        if unknown:
            raise ValueError(f"unknown settings: {', '.join(sorted(unknown))} (the settings are "
                             f"{', '.join(self.names())})")
        return dataclasses.replace(self, **changes)

    def mapping_options(self) -> dict[str, Any]:
        """The keyword arguments of :meth:`~aamclone.clone.Mapping.between` (and of
        :meth:`~aamclone.clone.Mapping.replace`) that these settings decide."""
        return {name: _copy(getattr(self, name)) for name in self.names(mapping=True)}

    def as_dict(self) -> dict[str, Any]:
        """Every option by name, as plain JSON values (:meth:`from_dict` reads them back)."""
        return {name: _copy(getattr(self, name)) for name in self.names()}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> CloneSettings:
        """Settings from options by name (as :meth:`as_dict` gives them; those left out keep
        their defaults). ``ValueError`` for an unknown name or a bad value."""
        return cls().replace(**values)


def _copy(value: Any) -> Any:
    return dict(value) if isinstance(value, dict) else value


def _checked(f: dataclasses.Field, value: Any) -> Any:
    """``value`` of the option ``f`` checked and normalised (see :func:`_option`)."""
    meta, name = f.metadata, f.name
    if value is None and meta["none_as"] is not None:
        value = meta["none_as"]
    if value is None:
        if meta["optional"]:
            return None
        raise ValueError(f"{name} must be given, got None")
    kind = meta["kind"]
    if kind == "choice":
        if not isinstance(value, str) or value not in meta["choices"]:
            raise ValueError(f"{name} must be one of {', '.join(meta['choices'])}, "
                             f"got {value!r}")
        return value
    if kind == "bool":
        if not isinstance(value, bool) and value not in (0, 1):
            raise ValueError(f"{name} must be True or False, got {value!r}")
        return bool(value)
    if kind == "gains":
        return _checked_gains(name, value, meta["choices"])
    number = _number(name, value)
    if meta["off_at"] is not None and number <= meta["off_at"]:
        return None  # e.g. k: no clamping
    _check_bounds(name, value, number, meta["bounds"])
    return number


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None


def _check_bounds(name: str, value: Any, number: float, bounds: tuple) -> None:
    """ValueError unless ``number`` (given as ``value``) is within ``bounds`` (``(low, high)``:
    a closed range; a high of None: above low)."""
    low, high = bounds
    if high is None:
        if not number > low:
            raise ValueError(f"{name} must be above {low:g} (or None), got {value!r}")
    elif not low <= number <= high:
        high_text = "inf" if math.isinf(high) else f"{high:g}"
        what = f"at least {low:g}" if math.isinf(high) else f"in [{low:g}, {high_text}]"
        raise ValueError(f"{name} must be {what}, got {value!r}")


def _checked_gains(name: str, value: Any, regions: tuple) -> dict[str, float] | None:
    """Region gains as a fresh ``{region: float}`` (None when there are none)."""
    try:
        items = dict(value).items()
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a dict of region -> gain, got {value!r}") from None
    gains = {}
    for region, gain in items:
        if region not in regions:
            raise ValueError(f"{name}: unknown region {region!r} (known: "
                             f"{', '.join(sorted(regions))})")
        gains[str(region)] = _number(f"{name}[{region!r}]", gain)
        _check_bounds(f"{name}[{region!r}]", gain, gains[str(region)], GAIN_RANGE)
    return gains or None
