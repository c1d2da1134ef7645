"""Tracking a face through video with an AAM, (re)initialised by a landmarker.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the centre
of the top-left pixel; frames are RGB uint8 ``(H, W, 3)`` (or grey ``(H, W)``).
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..model import AAM

if TYPE_CHECKING:  # the landmarker is imported only when a tracker first redetects
    from ..landmarks import Landmarker
from ._lk import FitResult, LucasKanadeFitter, ProjectOutFitter, SimultaneousFitter, to_grey


class TrackStatus(enum.StrEnum):
    """What the tracker did with a frame; a ``str``, so it compares and prints as its value.

    >>> TrackStatus.LOST == "lost", f"{TrackStatus.REDETECTED}"
    (True, 'redetected')
    """

    TRACKED = "tracked"
    REDETECTED = "redetected"
    LOST = "lost"

    @classmethod
    def counts(cls) -> dict[str, int]:
        """A zero count per status, keyed by its name (for tallies of a run)."""
        return {s.value: 0 for s in cls}


TRACKED, REDETECTED, LOST = TrackStatus.TRACKED, TrackStatus.REDETECTED, TrackStatus.LOST

_FITTERS = {"project-out": ProjectOutFitter, "simultaneous": SimultaneousFitter}

#: How strongly each iBUG 68 point of the fit is held to the landmarker's (``anchor`` of
#: :meth:`LucasKanadeFitter.fit`, in units of the image term's mean curvature): the mouth
#: (points 48-67) 1.0, the rest 0.1. Unheld, the fit drifts where the appearance model cannot
#: explain the face: on lp_d6's tongue-out and lopsided mouths it opened shut lips and
#: moved the lower lip onto the chin (mouth-opening r with dlib on every frame 0.93, error
#: 0.026 IOD; self-reenactment mouth r 0.70). Held like this: 0.96 and 0.022, and 0.82. The
#: other points gain little from the landmarker and would take on its jitter (its points are
#: whole pixels): frame-to-frame acceleration of the points (median, IODs) on cap13_edit2
#: 0.0036 unheld, 0.0060 like this, 0.0100 with the landmarker's points projected onto the
#: model unrefined, 0.0232 the landmarker's own.
IBUG68_ANCHOR = np.r_[np.full(48, 0.1), np.full(20, 1.0)]
#: The anchor holds a fit only where the model does not explain the image better free of it
#: (issue 33): every this many frames (the second value) the fit is made both held and free,
#: and it is left free from then on where the free fit's residual
#: (:attr:`~aamclone.fit.FitResult.residual`) is at most the first value times the held
#: one's, held where it is not, either way on two frames running (a comparison that goes the
#: other way is made again on the next frame); a free fit whose residual grows past its last
#: compared one over that share is compared again at once. The ratio, not the residual: the
#: residual's level is the clip's (on the 15 shared clips' own models, medians 1.7-7.9 grey
#: levels) while the ratio tells the cases apart. On real frames the free fit explains the
#: image hardly better (free over held residual, per clip median 0.97-1.00, 10th percentile
#: 0.90-0.97; at most 0.75 on 0-3% of frames, never on two frames running); on lp_d6's model
#: rendering itself (``bench_fit.py --truth``, exact points known) far better (median 0.53; at
#: most 0.75 on 89% of frames, on two running 83%), and held there the fit took on the
#: landmarker's error (NME 0.0071; free 0.0007). Left free on one frame's ratio under 0.8,
#: lp_d19's first frame (0.79) went free and its model's fit shut the mouth (opening 0.011
#: IODs, held 0.025, dlib 0.030) for the seven frames to the next comparison:
#: self-reenactment's gap 0.65 -> 0.61.
ANCHOR_FREE = (0.75, 8)


def built_from_landmarker(aam: AAM) -> bool:
    """Whether ``aam``'s training points came from a landmarker (a model built from video or
    one photo: ``info["landmarker"]`` or ``info["one_shot"]``), not from hand-placed points.

    Such a model is no more accurate than its landmarker where it cannot explain the face (on
    lp_d6's tongue-out mouths its unheld fit opened shut lips), so the tracker holds it to the
    landmarker (:data:`IBUG68_ANCHOR`) where it does not explain the face better free
    (:data:`ANCHOR_FREE`). Pass ``info={"landmarker": name}`` to
    :func:`~aamclone.model.build_aam` when building from a landmarker's points yourself.
    """
    return bool(aam.info.get("landmarker") or aam.info.get("one_shot"))


@dataclass
class TrackResult:
    """The tracker's answer for one frame: what it did, and the fit it kept.

    Attributes
    ----------
    status : TrackStatus
        ``"tracked"`` (fitted from the previous frame, or from the landmarker's points in its
        previous box with ``init="landmarker"``), ``"redetected"`` (the landmarker searched the
        whole frame and the fit started from its points: the first frame, after a loss, on low
        quality, or every ``redetect_every`` frames) or ``"lost"`` (no face).
    points : (n, 2) float64
        The face's landmarks in image pixels (the fit's, smoothed if the tracker smooths); all
        NaN when lost.
    fit : FitResult or None
        The fit of this frame (None when lost); :attr:`pose`, :attr:`p`, :attr:`lam`,
        :attr:`quality` and :attr:`residual` are its.
    track_ms : float
        Wall time of this :meth:`Tracker.track` call, landmarker calls included.
    landmarker_called : bool
        Whether the landmarker ran on this frame.
    n_iterations : int
        Gauss-Newton iterations run (all fits of the frame together).
    landmarks : (n, 2) float64 or None
        The landmarker's own points on this frame (its last answer), None where it did not
        run or found nothing. The fit can stray from them where the model explains the image
        poorly (lp_d6's wide-open eyes: the fit's lids closed onto the iris, eye-opening r
        with the landmarker 0.17 over 150 frames); :class:`~aamclone.session.CloneSession`
        takes the eyelids from them.
    """

    status: str
    points: np.ndarray
    fit: FitResult | None
    track_ms: float
    landmarker_called: bool = False
    n_iterations: int = 0
    landmarks: np.ndarray | None = None

    @property
    def pose(self) -> np.ndarray | None:
        """Frame -> image similarity (2, 3) of the fit (None when lost)."""
        return None if self.fit is None else self.fit.pose

    @property
    def p(self) -> np.ndarray | None:
        return None if self.fit is None else self.fit.p

    @property
    def lam(self) -> np.ndarray | None:
        return None if self.fit is None else self.fit.lam

    @property
    def quality(self) -> float:
        """The fit's quality in [0, 1] (0 when lost); see :meth:`LucasKanadeFitter.quality`."""
        return 0.0 if self.fit is None else self.fit.quality

    @property
    def residual(self) -> float:
        """RMS residual of the final fit, grey levels (NaN when lost)."""
        return math.nan if self.fit is None else self.fit.residual


class OneEuroFilter:
    """One-Euro low-pass filter (Casiez, Roussel & Vogel, CHI 2012) for point arrays.

    The cut-off frequency rises with the speed of the signal, ``fc = min_cutoff + beta |dx/dt|``,
    so slow jitter is smoothed and fast motion (an opening mouth) passes with little lag. Speeds
    are per point, in pixels per second; ``beta`` is per pixel-per-second.

    Parameters
    ----------
    min_cutoff : float
        Cut-off (Hz) at rest.
    beta : float
        Cut-off increase per pixel/second of speed.
    d_cutoff : float
        Cut-off (Hz) of the speed estimate.
    """

    def __init__(self, min_cutoff: float = 1.5, beta: float = 0.05, d_cutoff: float = 1.0):
        self.min_cutoff = float(min_cutoff)
        self.beta = float(beta)
        self.d_cutoff = float(d_cutoff)
        self.reset()

    def reset(self) -> None:
        """Forget the history (the next value passes unchanged)."""
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    @staticmethod
    def _alpha(cutoff: np.ndarray | float, dt: float) -> np.ndarray | float:
        tau = 1.0 / (2.0 * np.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        """Filter value ``x`` (n, 2) at time ``t`` (s); returns the filtered (n, 2)."""
        x = np.asarray(x, dtype=np.float64)
        if self._x is None or self._t is None or t <= self._t:
            self._x, self._dx, self._t = x.copy(), np.zeros(x.shape[0]), t
            return x.copy()
        dt = t - self._t
        speed = np.linalg.norm(x - self._x, axis=1) / dt
        a_d = self._alpha(self.d_cutoff, dt)
        self._dx = a_d * speed + (1 - a_d) * self._dx
        a = self._alpha(self.min_cutoff + self.beta * self._dx, dt)
        self._x = a[:, None] * x + (1 - a[:, None]) * self._x
        self._t = t
        return self._x.copy()


class Tracking(Protocol):
    """What the clone loop needs of a tracker (:class:`Tracker`, or a replay of a tracked
    run): one result per frame, and a way to start again."""

    def track(self, image: np.ndarray, time_s: float | None = None) -> TrackResult: ...

    def reset(self) -> None: ...


class Tracker:
    """Follow one face through video frames with an AAM.

    The first frame (and any after a loss) is initialised by the landmarker: its points are
    projected onto the model and refined by the fitter. Each next frame starts from the previous
    fit (``init="previous"``) or from the landmarker's points found in the box of the previous
    fit (``init="landmarker"``, about 1-3 ms more a frame with dlib, and more accurate on fast
    motion). When the fit's quality falls below ``quality_threshold`` (or every
    ``redetect_every`` frames) the landmarker searches the whole frame; if it finds no face the
    frame is ``"lost"`` and its points are NaN.

    Parameters
    ----------
    aam : AAM
        The person's model; its points must be the landmarker's (e.g. iBUG 68).
    landmarker : callable
        ``landmarker(image, previous_box=None) -> object with .points (n, 2) or None``. With
        ``previous_box`` it should fit in that box without searching (as
        :class:`aamclone.landmarks.Landmarker` does); boxes are made from points by its
        ``box_from_points(points)`` if it has one, else by ``Box.from_points``.
    fitter : {"project-out", "simultaneous"} or LucasKanadeFitter
        The fitting algorithm (a name builds one on ``aam`` with ``n_pixels``).
    init : {"landmarker", "previous"}
        Where each tracked frame's fit starts (see above). Default ``"landmarker"``: on
        ``lp_d6.mp4`` it agrees better with per-frame dlib landmarks (median 0.034 vs 0.043
        inter-ocular distances) and cannot drift when the model does not cover an expression
        (``lp_d18.mp4``: 0.058 vs 0.11); on IMM stills with human annotation, dlib's points
        refined by the AAM are as accurate as dlib's alone (0.024 IOD on eye and mouth corners
        and chin). The fit is then held to the landmarker's points (``anchor``). It costs
        dlib's predictor every frame (median about 2.9 ms a frame in all,
        against 1.2 ms for ``"previous"``, on a loaded 2-core machine).
    redetect_every : int, optional
        Also search the whole frame every this many frames.
    quality_threshold : float
        Below this fit quality the face is searched for again.
    smoothing : OneEuroFilter, float or None
        Temporal smoothing of the output points: a filter, or a ``min_cutoff`` (Hz) for a
        default One-Euro filter. Off by default (it did not lower the error on our videos).
    max_iters, tol : int, float
        Passed to :meth:`LucasKanadeFitter.fit` for tracked frames (redetected frames get
        ``2 * max_iters``). With ``init="landmarker"`` they default to 5 and 0.15 px RMS (the
        start is close: on ``bench_fit.py --truth`` the fit then stops after 3.6 iterations on
        average, at the NME of 5, and self-reenactment closes the same gap; 0.25 px stopped
        after 3 and lost 0.01 of the gap), otherwise to 10 and 0.05 px.
    n_pixels : int, optional
        Working reference-frame size for a fitter made here (default 10 000, see
        :class:`~aamclone.fit.LucasKanadeFitter`).
    fps : float
        Frame rate assumed for smoothing when :meth:`track` is given no time.
    anchor : float or (n,) float, optional
        With ``init="landmarker"``, how strongly the fit is held to the landmarker's points
        (a weight, or one per point; 0 lets the image alone decide; see
        :meth:`LucasKanadeFitter.fit`). Default :data:`IBUG68_ANCHOR` for a 68-point model
        built from a landmarker's points (:func:`built_from_landmarker`), else 0: a model of
        hand-placed points explains its person's face better than the landmarker places it,
        and held to the landmarker its fit takes on the landmarker's error. Even so, a fit
        is held only where the model does not explain the image better free (ANCHOR_FREE).
    """

    def __init__(
        self,
        aam: AAM,
        landmarker: Landmarker,
        fitter: str | LucasKanadeFitter = "project-out",
        init: str = "landmarker",
        redetect_every: int | None = None,
        quality_threshold: float = 0.35,
        smoothing: OneEuroFilter | float | None = None,
        max_iters: int | None = None,
        tol: float | None = None,
        n_pixels: int | None = 10_000,
        fps: float = 30.0,
        anchor: float | np.ndarray | None = None,
    ) -> None:
        if isinstance(fitter, str):
            try:
                fitter = _FITTERS[fitter](aam, n_pixels=n_pixels)
            except KeyError:
                raise ValueError(
                    f"unknown fitter {fitter!r} (choose from {', '.join(_FITTERS)})"
                ) from None
        if init not in ("previous", "landmarker"):
            raise ValueError(f"init must be 'previous' or 'landmarker', got {init!r}")
        if redetect_every is not None and redetect_every < 1:
            raise ValueError(f"redetect_every must be >= 1, got {redetect_every}")
        self.aam = aam
        self.landmarker = landmarker
        self.fitter: LucasKanadeFitter = fitter
        self.init = init
        self.redetect_every = redetect_every
        self.quality_threshold = float(quality_threshold)
        if isinstance(smoothing, int | float):
            smoothing = OneEuroFilter(min_cutoff=float(smoothing))
        self.smoothing: OneEuroFilter | None = smoothing
        if max_iters is None:
            max_iters = 5 if init == "landmarker" else 10
        self.max_iters = int(max_iters)
        if tol is None:
            tol = 0.15 if init == "landmarker" else 0.05
        self.tol = float(tol)
        self.fps = float(fps)
        if anchor is None:
            from ..landmarks import is_ibug68

            anchor = IBUG68_ANCHOR if init == "landmarker" and is_ibug68(aam.n_points) \
                and built_from_landmarker(aam) else 0.0
        anchor = np.array(anchor, dtype=np.float64)
        if anchor.ndim > 1 or np.any(anchor < 0) or anchor.size not in (1, aam.n_points):
            raise ValueError(f"anchor must be a weight >= 0 or one per point, got {anchor}")
        self.anchor = anchor
        self.reset()

    def reset(self) -> None:
        """Forget the face: the next frame is initialised by the landmarker."""
        self._previous: FitResult | None = None
        self._since_detection = 0
        self._frame = 0
        self._hold()
        if self.smoothing is not None:
            self.smoothing.reset()

    def _hold(self) -> None:
        """Start over held to the landmarker, comparing on the next fit (ANCHOR_FREE)."""
        self._free = False  # whether fits are left free of the anchor
        self._free_residual = 0.0  # the free fit's residual when last compared
        self._against = 0  # comparisons running that found the other way better
        self._since_compared = ANCHOR_FREE[1]

    def load(self) -> None:
        """Load the landmarker's model files now (its ``load()``, if it has one)."""
        load = getattr(self.landmarker, "load", None)
        if load is not None:
            load()

    # -- helpers ----------------------------------------------------------------------------
    def _box(self, points: np.ndarray):
        maker = getattr(self.landmarker, "box_from_points", None)
        if maker is not None:
            return maker(points)
        from ..landmarks import Box

        return Box.from_points(points)

    def _landmarks(self, image: np.ndarray, box=None) -> np.ndarray | None:
        found = self.landmarker(image, box) if box is not None else self.landmarker(image)
        if found is None:
            return None
        points = np.asarray(found.points, dtype=np.float64)
        if points.shape != (self.aam.n_points, 2) or not np.all(np.isfinite(points)):
            return None
        return points

    def _fit(self, image: np.ndarray, start: np.ndarray, anchor: np.ndarray | None,
             max_iters: int, grey: np.ndarray) -> tuple[FitResult, int]:
        """The fit from ``start``, held to ``anchor`` (the landmarker's points, or None) unless
        the model explains the image better free of it (ANCHOR_FREE), and the iterations it
        took."""
        def fit(from_points, held):
            return self.fitter.fit(image, from_points, max_iters=max_iters, tol=self.tol,
                                   grey=grey, anchor=anchor if held else None,
                                   anchor_weight=self.anchor)

        if anchor is None or not np.any(self.anchor > 0):
            result = fit(start, anchor is not None)
            return result, result.n_iterations
        share, every = ANCHOR_FREE
        self._since_compared += 1
        result = fit(start, not self._free)
        n = result.n_iterations
        if self._since_compared >= every or (
                self._free and not result.residual * share <= self._free_residual):
            if self._free:
                free, held = result, fit(start, True)
                n += held.n_iterations
            else:
                held, free = result, fit(result.points, False)
                n += free.n_iterations
            better = bool(free.residual <= share * held.residual)
            # The other way on two frames running (confirmed on the next frame) changes it.
            self._against = 0 if better == self._free else self._against + 1
            if self._against >= 2:
                self._free, self._against = better, 0
            self._free_residual = free.residual
            self._since_compared = every - 1 if self._against else 0
            result = free if self._free else held
        return result, n

    def _lost(self, t0: float, called: bool) -> TrackResult:
        self._previous = None
        self._hold()
        if self.smoothing is not None:
            self.smoothing.reset()
        nan = np.full((self.aam.n_points, 2), np.nan)
        return TrackResult(LOST, nan, None, (time.perf_counter() - t0) * 1e3, called)

    # -- tracking ---------------------------------------------------------------------------
    def track(self, image: np.ndarray, time_s: float | None = None) -> TrackResult:
        """Fit the face in the next frame.

        Parameters
        ----------
        image : (H, W, 3) RGB uint8 (or grey) frame
        time_s : float, optional
            The frame's time (for smoothing); default ``frame_number / fps``.

        Returns
        -------
        TrackResult
        """
        t0 = time.perf_counter()
        t = self._frame / self.fps if time_s is None else float(time_s)
        self._frame += 1
        grey = to_grey(image)
        called = False
        iterations = 0
        result: FitResult | None = None
        status = TRACKED
        prev = self._previous
        landmarks = None
        due = self.redetect_every is not None and self._since_detection + 1 >= self.redetect_every
        if prev is not None and not due:
            start, anchor = prev.points, None
            if self.init == "landmarker":
                called = True
                found = self._landmarks(image, self._box(prev.points))
                if found is not None:
                    start = anchor = landmarks = found
            result, n = self._fit(image, start, anchor, self.max_iters, grey)
            iterations += n
            self._since_detection += 1
        if result is None or result.quality < self.quality_threshold:
            called = True
            found = self._landmarks(image)
            if found is None:
                return self._lost(t0, called)
            landmarks = found
            result, n = self._fit(image, found, found if self.init == "landmarker" else None,
                                  2 * self.max_iters, grey)
            iterations += n
            status = REDETECTED
            self._since_detection = 0
            if not np.all(np.isfinite(result.points)):
                return self._lost(t0, called)
        self._previous = result
        points = result.points
        if self.smoothing is not None:
            points = self.smoothing(points, t)
        return TrackResult(status, points, result, (time.perf_counter() - t0) * 1e3, called,
                           iterations, landmarks)


def default_tracker(aam: AAM, **options: Any) -> Tracker:
    """A :class:`Tracker` with the package's 68-point dlib landmarker, as the commands use it.

    The landmarker runs without its per-frame detector check (``verify=False``, ~1.5 ms saved a
    frame): the AAM fit's quality tells when the face is lost, and the detector then searches
    the whole frame. ``options`` go to :class:`Tracker`.
    """
    from ..errors import IncompatibleModelsError
    from ..landmarks import default_landmarker

    landmarker = default_landmarker(verify=False)
    if aam.scheme != landmarker.scheme:
        raise IncompatibleModelsError(
            f"the model's landmark scheme is {aam.scheme!r}; automatic tracking needs a "
            f"{landmarker.scheme!r} model (build one from video with 'aamclone build')"
        )
    return Tracker(aam, landmarker, **options)


class ReplayTracker:
    """Stands in for a Tracker inside a CloneSession: ``track`` returns :attr:`result`.

    Lets one real tracking pass drive several sessions (one per method): set :attr:`result` to
    the real tracker's result for a frame, then call each session's ``process`` on that frame.
    Other attributes are the real tracker's.
    """

    def __init__(self, tracker: Tracking) -> None:
        self.tracker = tracker
        self.result: TrackResult | None = None

    def track(self, image: np.ndarray, time_s: float | None = None) -> TrackResult:
        if self.result is None:
            raise RuntimeError("ReplayTracker.track called before a result was set")
        return self.result

    def reset(self) -> None:
        pass

    def __getattr__(self, name: str):
        return getattr(self.tracker, name)
