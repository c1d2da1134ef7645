"""The live loop: track the source, map each frame onto every target, composite the targets.

Convention: frames are RGB uint8 ``(H, W, 3)``; points ``(n, 2)`` float ``(x, y)`` pixels.
"""

from __future__ import annotations

import os
import threading
import warnings
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np

from .._threads import HelpingPool, single_threaded_libraries
from ..clone import HeadMotion, Mapping
from ..errors import AamcloneError
from ..fit import LOST, OneEuroFilter, Tracker, Tracking, TrackResult
from ..landmarks import iris_positions, is_ibug68
from ..model import AAM, apply_transform, fit_similarity
from ..render import MATTE_VERSION, DrivingFrame, TargetScene
from ._settings import CloneSettings
from ._tracking_process import TrackingProcess, TrackingProcessError, can_fork


@dataclass
class Target:
    """One cloning target: its model, the mapping onto it and the scene it is composited into."""

    name: str
    model: AAM
    mapping: Mapping
    scene: TargetScene
    motion: HeadMotion
    last: np.ndarray = field(repr=False)  # the last composite (held while the source is lost)
    active: bool = True  # rendered (an inactive target keeps its last output)
    #: The last rendered shape as mapped (target reference frame, (n, 2); None before the
    #: first): what the mapping asked for, beside what the output shows.
    shape: np.ndarray | None = field(default=None, repr=False)
    # The buffer the next composite goes to when frames overlap (``CloneSession.stream``):
    # ``last`` may still be read by the consumer of the previous frame.
    spare: np.ndarray | None = field(default=None, repr=False)
    # Scenes by appearance basis, so that switching methods back and forth is free.
    _scenes: dict = field(default_factory=dict, repr=False)


#: The speed coefficient (beta, per pixel a second) of the One-Euro filter on the head pose
#: (its cut-off at rest is :attr:`CloneSettings.pose_smoothing`).
POSE_SMOOTHING_BETA = 0.05
#: Frames a second assumed for smoothing when a frame comes without its time.
ASSUMED_FPS = 30.0
#: One-Euro smoothing (min cut-off, Hz; beta, per pixel a second) of the landmarker's points
#: that the mapped eyelids follow: its points are whole pixels, a few pixels of an eye's height,
#: and a blink (the lids cross the eye in about 0.1 s) still passes.
LID_SMOOTHING = 2.0
LID_SMOOTHING_BETA = 0.1


@dataclass
class CloneFrame:
    """What one source frame produced: the tracker's result and the source's parameters.

    ``p``, ``lam`` and ``pose`` are the source *model's* (its shape fit of the tracked points,
    its RGB appearance), which map onto the targets; the tracker's own grey fit is ``track.fit``.
    """

    track: TrackResult
    p: np.ndarray | None
    lam: np.ndarray | None
    outputs: list[np.ndarray]
    pose: np.ndarray | None = None
    image: np.ndarray | None = field(default=None, repr=False)  # the source frame itself
    #: ``post(output)`` of each target when :meth:`CloneSession.process` was given ``post``
    #: (e.g. its JPEG, encoded by the target's rendering thread).
    extras: list | None = field(default=None, repr=False)
    #: The landmarker's points on this frame, smoothed over time (None where it did not run):
    #: the driver's eyelids and brows, which the mappings take from here
    #: (:meth:`Mapping.apply_landmarks`).
    source_lids: np.ndarray | None = field(default=None, repr=False)
    #: Where the source's eyes look when already found (by the tracking process), else found
    #: on first use by :attr:`source_irises`.
    found_irises: np.ndarray | None = field(default=None, repr=False)

    @property
    def status(self) -> str:
        return self.track.status

    @property
    def source_points(self) -> np.ndarray:
        """The tracked source landmarks (n, 2), image pixels (NaN when lost)."""
        return self.track.points

    @property
    def track_ms(self) -> float:
        return self.track.track_ms

    @property
    def source_irises(self) -> np.ndarray | None:
        """Where the source's eyes look (:func:`~aamclone.landmarks.iris_positions`, (2, 2)),
        found once a frame for every target; None without a 68-point face."""
        if self.found_irises is None:
            # Between the landmarker's lids where it ran: the fit's can close onto the iris.
            pts = self.track.points if self.source_lids is None else self.source_lids
            if self.image is None or not is_ibug68(pts) or not np.all(np.isfinite(pts)):
                return None
            self.found_irises = iris_positions(self.image, pts)
        return self.found_irises


class CloneSession:
    """Clone a tracked source face onto several targets, frame by frame.

    Parameters
    ----------
    source : AAM
        The source's model (it tracks the source and defines ``p_s``, ``lam_s``).
    targets : list of (name, AAM)
        Target models on the source's reference frame, each with a portrait (the frame its face
        is composited into).
    tracker : Tracker
        Tracks the source (built on ``source``).
    settings : CloneSettings, optional
        The options of the clone (the mapping's, the head motion, the renderer, the background,
        the pose smoothing; default ``CloneSettings()``). :meth:`update` changes some of them
        while it runs.
    workers : int, optional
        Threads that render the targets (default: one per core, at most one per target; 0
        renders on the calling thread). The calling thread is one of them: it renders while
        it waits for the others, so the pool has ``workers - 1`` threads (one at least). The
        rendering kernels release the GIL, and each target has its own buffers.
    track_process : bool, optional
        Whether :meth:`stream` tracks in a process of its own, forked now (see
        :class:`~aamclone.session.TrackingProcess`), so that the tracking, which holds the GIL
        for much of its time, runs beside the rendering threads instead of taking turns with
        them. The results are the same. Default: where it can (:func:`can_fork`: Linux, more
        than one core, no other thread running; True forks beside other threads too, which
        is safe unless one of them is using a video decoder), the session has rendering threads
        (``workers`` not 0) and ``tracker`` is a :class:`~aamclone.fit.Tracker` (not a
        replay). The tracker's state is then that process's: :meth:`stream`
        continues it, while :meth:`process` and :meth:`analyse` use the session's own
        tracker, which streams leave as it was. A :class:`TrackingProcess` made by
        :meth:`TrackingProcess.early` is attached to the session and used as such (closed if
        the session has no use for one, as with the default).
    """

    def __init__(
        self,
        source: AAM,
        targets: list[tuple[str, AAM]],
        tracker: Tracking,
        settings: CloneSettings | None = None,
        *,
        workers: int | None = None,
        track_process: bool | None = None,
    ) -> None:
        if settings is None:
            settings = CloneSettings()
        elif not isinstance(settings, CloneSettings):
            raise TypeError(f"settings must be a CloneSettings (e.g. CloneSettings(method="
                            f"'map')), got {settings!r}")
        self.source = source
        self.tracker = tracker
        # The settings in force, and those asked for (by update) that the next frame applies.
        self._applied = self._requested = settings
        self._active_requested: set[str] | None = None
        # The head pose, smoothed as the image positions of three frame points about the face.
        centre = source.frame.points.mean(axis=0)
        half = 0.5 * float(np.ptp(source.frame.points[:, 0]))
        self._pose_points = centre + np.array([[0.0, 0.0], [half, 0.0], [0.0, half]])
        self._pose_filter = (None if settings.pose_smoothing is None else OneEuroFilter(
            min_cutoff=settings.pose_smoothing, beta=POSE_SMOOTHING_BETA))
        self._lid_filter = OneEuroFilter(min_cutoff=LID_SMOOTHING, beta=LID_SMOOTHING_BETA)
        # Where the source's eyes look at rest: a photo's irises turn from it (made when first
        # a target does).
        self._gaze_rest: GazeRest | None = None
        self._analysed = 0
        self.targets: list[Target] = []
        self._lock = threading.Lock()
        if workers is None:
            workers = max(1, min(os.cpu_count() or 1, len(targets)))
        early = track_process if isinstance(track_process, TrackingProcess) else None
        if early is not None:
            track_process = None
        if track_process is None:
            # Only a tracker of its own (a replay is fed by the parent, frame by frame).
            track_process = workers > 0 and isinstance(tracker, Tracker) and can_fork(
                alone=early is None)
        elif track_process and not can_fork(alone=False):
            raise ValueError("track_process needs a fork (Linux) and more than one core")
        if early is not None and not track_process:
            early.close()
            early = None
        if early is not None:
            try:
                early.attach(self)
            except BaseException:
                early.close()
                raise
        # Forked before the rendering threads start (see TrackingProcess), and before the
        # targets are prepared: the child loads the landmarker's files meanwhile.
        self._tracking = early or (TrackingProcess(self) if track_process else None)
        self._pool: HelpingPool | None = None  # (made once the targets are prepared)
        try:
            for name, model in targets:
                self.targets.append(self._prepare_target(name, model))
        except BaseException:
            self.close()
            raise
        # Even one worker helps: it renders frame i while the caller tracks frame i + 1. The
        # caller renders too while it waits, so the pool has a thread fewer (one at least).
        self._pool = HelpingPool(max(workers - 1, 1), "aamclone-render") if workers > 0 else None

    def _prepare_target(self, name: str, model: AAM) -> Target:
        """The target ``name``: ``model``'s mapping from the source and the scene of its
        portrait, as the session's settings say."""
        if model.portrait is None:
            raise AamcloneError(
                f"target {name}: the model has no portrait frame to composite into; "
                "rebuild it with this version of aamclone"
            )
        settings = self._applied
        mapping = Mapping.between(self.source, model, **settings.mapping_options())
        image, points = model.portrait
        cache = model.portrait_cache or {}
        # (A cache made by another version of the segmentation is made again.)
        person = ((cache["matte"], cache["plate"])
                  if "matte" in cache and "plate" in cache
                  and model.info.get("matte_version") == MATTE_VERSION else None)
        scene = TargetScene.from_image(
            model, image, points, appearance_model=mapping.appearance_model,
            renderer=settings.renderer, appearance_detail=settings.appearance_detail,
            background=settings.background, person=person,
            # One person (NaN: two): the face is drawn from the target's frame
            # nearest the clone, and the driver's own appearance is right about the
            # eyes too.
            base_choice=mapping.one_person >= 0.5,
            eye_detail_fade=not mapping.one_person >= 0.5,
        )
        # Always kept (follow 0: a still head), so that turning head motion on
        # mid-session measures it from the same first frame.
        motion = HeadMotion(self.source.frame.points.mean(axis=0), follow=settings.head_motion)
        target = Target(name, model, mapping, scene, motion, scene.image.copy())
        target._scenes[id(mapping.appearance_model)] = scene
        return target

    @property
    def track_process(self) -> bool:
        """Whether :meth:`stream` tracks in a process of its own."""
        return self._tracking is not None

    @property
    def tracking(self) -> TrackingProcess | None:
        """The process that tracks for :meth:`stream` (None: tracking in this one)."""
        return self._tracking

    def close(self) -> None:
        """Stop the rendering threads and the tracking process."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._tracking is not None:
            self._tracking.close()
            self._tracking = None

    def __enter__(self) -> CloneSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- settings that change while it runs ---------------------------------------------------
    #: What :meth:`update` takes: the settings a running session changes (those of the mapping
    #: and ``head_motion``: ``CloneSettings.names(live=True)``) and ``active`` (the names of
    #: the targets to render).
    OPTIONS = (*CloneSettings.names(live=True), "active")

    def update(self, **changes) -> CloneSettings:
        """Change settings from any thread; they take effect from the next rendered frame.

        Takes the settings in :data:`OPTIONS` (``method``, ``gain``, ``region_gains``, ``k``,
        ``head_motion``, ...; see :class:`CloneSettings`) and ``active`` (names of the targets
        to render; the others keep their last output). Values are checked here, so a bad one
        raises ``ValueError`` in the caller's thread and changes nothing. Returns the settings
        asked for (:attr:`settings`).
        """
        active = changes.pop("active", None)
        fixed = set(changes) & set(CloneSettings.names()) - set(self.OPTIONS)
        if fixed:
            raise ValueError(f"{', '.join(sorted(fixed))}: fixed while a session runs (these "
                             f"change: {', '.join(self.OPTIONS)})")
        unknown = set(changes) - set(self.OPTIONS)
        if unknown:
            raise ValueError(f"unknown settings: {', '.join(sorted(unknown))}")
        if active is not None:
            names = {t.name for t in self.targets}
            active = set(active)
            if active - names:
                raise ValueError(f"no target named {', '.join(sorted(active - names))} "
                                 f"(targets: {', '.join(sorted(names))})")
        with self._lock:
            settings = self._requested.replace(**changes)
            options = settings.mapping_options()
            if self.targets and options != self._applied.mapping_options():
                # The mapping's own checks (region gains need 68 points), here rather than on
                # the rendering thread when the change is applied.
                self.targets[0].mapping.check_options(**options)
            self._requested = settings
            if active is not None:
                self._active_requested = active
        return settings

    @property
    def settings(self) -> CloneSettings:
        """The session's settings: those it was made with, changed by :meth:`update` (changes
        take effect from the next rendered frame)."""
        return self._requested

    @property
    def active(self) -> list[str]:
        """The names of the targets rendered (with :meth:`update`'s change)."""
        chosen = self._active_requested
        return [t.name for t in self.targets
                if (t.active if chosen is None else t.name in chosen)]

    def _apply_pending(self) -> None:
        """Apply :meth:`update`'s changes (called between frames, when no render runs)."""
        with self._lock:
            settings, active = self._requested, self._active_requested
            self._active_requested = None
        if settings is self._applied and active is None:
            return
        old, self._applied = self._applied, settings
        remap = settings.mapping_options() != old.mapping_options()
        follow = settings.head_motion != old.head_motion
        if not (remap or follow or active is not None):
            return
        for t in self.targets:
            if active is not None:
                t.active = t.name in active
            if follow:
                t.motion.follow = settings.head_motion
            if remap:
                t.mapping = t.mapping.replace(**settings.mapping_options())
                app = t.mapping.appearance_model
                if id(app) not in t._scenes:
                    t._scenes[id(app)] = t.scene.with_appearance(app)
                t.scene = t._scenes[id(app)]

    @property
    def _pending(self) -> bool:
        """Whether :meth:`update` asked for changes that no frame has applied yet."""
        return self._requested is not self._applied or self._active_requested is not None

    def _render(self, t: Target, frame: CloneFrame, out: np.ndarray,
                driving: DrivingFrame | None) -> np.ndarray:
        shape, lam_t = t.mapping.apply(frame.p, frame.lam)
        shape = t.mapping.apply_landmarks(shape, frame.source_lids)
        t.shape = shape
        # The motion is followed (follow 0: the pose it gives is the portrait's) so that its
        # reference stays the first tracked frame whatever the setting.
        moved = t.motion.target_pose(frame.pose, t.scene.pose)
        target_pose = None if t.motion.follow == 0.0 else moved
        return t.scene.render(shape, lam_t, target_pose, out=out, source=driving)

    def analyse(self, image: np.ndarray, time_s: float | None = None) -> CloneFrame:
        """Track ``image`` and compute the source's parameters (nothing is rendered yet)."""
        res = self.tracker.track(image, time_s)
        t = self._analysed / ASSUMED_FPS if time_s is None else float(time_s)
        self._analysed += 1
        if res.status == LOST:
            if self._pose_filter is not None:
                self._pose_filter.reset()
            self._lid_filter.reset()
            return CloneFrame(res, None, None, [])
        # The source's parameters in the source model (pose apart), and its RGB appearance.
        pose, p = self.source.shape_model.fit(res.points, iterations=2)
        if self._pose_filter is not None:
            moved = self._pose_filter(apply_transform(pose, self._pose_points), t)
            pose = fit_similarity(self._pose_points, moved)
        lam = self.source.appearance_model.project(self.source.sample(image, res.points))
        return CloneFrame(res, p, lam, [], pose, image, source_lids=self._lids_of(res, t))

    def _lids_of(self, res: TrackResult, t: float) -> np.ndarray | None:
        """The landmarker's points of a frame, smoothed (see :data:`LID_SMOOTHING`); None, and
        the smoothing reset, where it has none (lost, or the landmarker did not run)."""
        if res.landmarks is None or not is_ibug68(res.landmarks):
            self._lid_filter.reset()
            return None
        return self._lid_filter(res.landmarks, t)

    def render(self, frame: CloneFrame, post=None,
               after: list[Future] | None = None, each=None) -> list[Future]:
        """Start rendering every target for an analysed frame; futures of the output frames.

        The outputs are the targets' own buffers: consume (copy or encode) them before the
        next :meth:`render`. Lost frames give each target's last output again. With ``post``,
        the futures give ``post(output)`` instead, computed in the rendering thread.

        ``after``: the futures of the previous frame, still running. Each target's job then
        starts when its own previous job is done (no barrier between frames; a job is queued
        only once it can run, so no rendering thread waits on another) and renders into its
        spare buffer, so that the previous outputs stay valid while this frame renders (they
        are overwritten by the render after this one).

        ``each(index, output)``, if given, is called by the rendering thread with every
        target's output as soon as it is ready (a target's calls come in frame order): e.g. an
        encoder that reads the frame while it is still in that core's cache.
        """
        if self._pending and after is not None:
            self._wait(after)  # settings change only between frames that are finished
        self._apply_pending()
        overlap = after is not None and self._pool is not None
        if overlap:
            for t in self.targets:
                if t.spare is None:
                    t.spare = np.empty_like(t.last)
        previous = after if overlap else [None] * len(self.targets)
        # Where the driver looks at rest, followed frame by frame where a photo turns with it.
        rest = None
        if frame.image is not None and frame.p is not None and any(
                t.active and t.scene.turns_irises for t in self.targets):
            if self._gaze_rest is None:
                self._gaze_rest = GazeRest(rest_irises(self.source))
            rest = self._gaze_rest.update(frame.source_irises)
        # One driving frame for every target: its eyes' whites measured once, where they look
        # found once (by the frame) and only if a target uses the gaze.
        driving = None if frame.image is None else DrivingFrame(
            frame.image, frame.source_points, find_irises=lambda: frame.source_irises,
            rest_irises=rest)

        def job(index: int, t: Target):
            if t.active and frame.p is not None:
                if overlap:
                    out = self._render(t, frame, t.spare, driving)
                    t.spare, t.last = t.last, out
                else:
                    out = self._render(t, frame, t.last, driving)
            else:
                out = t.last
            if each is not None:
                each(index, out)
            return out if post is None else post(out)

        if self._pool is None:
            return [_done(job(i, t)) for i, t in enumerate(self.targets)]
        return [self._pool.submit_after(prev, job, i, t)
                if overlap or (t.active and frame.p is not None) else _done(job(i, t))
                for i, (t, prev) in enumerate(zip(self.targets, previous, strict=True))]

    def _wait(self, futures: list[Future]) -> list:
        """The results of ``futures``, rendering queued jobs on this thread meanwhile."""
        if self._pool is not None:
            self._pool.help_until(futures)
        return [f.result() for f in futures]

    def process(self, image: np.ndarray, time_s: float | None = None,
                post=None) -> CloneFrame:
        """Track ``image`` and render every target (:meth:`analyse` then :meth:`render`).

        With ``post``, ``frame.extras`` holds ``post(output)`` of each target, computed in the
        targets' rendering threads (e.g. encoding them in parallel).
        """
        frame = self.analyse(image, time_s)
        if post is None:
            frame.outputs = self._wait(self.render(frame))
        else:
            pairs = self._wait(self.render(frame, lambda out: (out, post(out))))
            frame.outputs = [out for out, _ in pairs]
            frame.extras = [extra for _, extra in pairs]
        return frame

    def stream(self, frames, each=None) -> Iterator[tuple[object, CloneFrame]]:
        """Clone a stream of :class:`~aamclone.video.Frame`, overlapping work across frames.

        While the targets of frame ``i`` render in the worker threads, frame ``i + 1`` is
        tracked (in a process of its own with ``track_process``), and its targets start
        rendering as each finishes frame ``i`` (into a second buffer), so that neither the
        slowest target nor the consumer of frame ``i`` holds the others up. Yields
        ``(frame, result)`` in order; ``result.outputs`` are valid until the next item is
        requested. ``each``: see :meth:`render`.
        """
        pending = None
        with single_threaded_libraries():
            for item in frames:
                analysed = self._analyse_ahead(item.image, item.time_s)
                # Without rendering threads, rendering is done here and now, into the buffers
                # of the previous frame: that one is consumed first.
                futures = (self.render(analysed, after=pending[2] if pending else None,
                                       each=each)
                           if self._pool is not None else None)
                if pending is not None:
                    prev_item, prev, prev_futures = pending
                    prev.outputs = self._wait(prev_futures)
                    yield prev_item, prev
                if futures is None:
                    futures = self.render(analysed, each=each)
                pending = (item, analysed, futures)
            if pending is not None:
                prev_item, prev, futures = pending
                prev.outputs = self._wait(futures)
                yield prev_item, prev

    def _analyse_ahead(self, image: np.ndarray, time_s: float | None) -> CloneFrame:
        """:meth:`analyse` by the tracking process if there is one (here, from now on, if it
        has died)."""
        if self._tracking is None:
            return self.analyse(image, time_s)
        gaze = any(t.scene.uses_gaze for t in self.targets if t.active)
        try:
            track, p, lam, pose, irises = self._tracking.analyse(image, time_s, gaze)
        except TrackingProcessError as exc:
            warnings.warn(f"{exc}: tracking in this process from here on (the face is "
                          "detected again)", RuntimeWarning, stacklevel=3)
            self._tracking.close()
            self._tracking = None
            self.tracker.reset()
            if self._pose_filter is not None:
                self._pose_filter.reset()
            return self.analyse(image, time_s)
        t = self._analysed / ASSUMED_FPS if time_s is None else float(time_s)
        self._analysed += 1
        return CloneFrame(track, p, lam, [], pose, image, source_lids=self._lids_of(track, t),
                          found_irises=irises)


class GazeRest:
    """Where a driver's eyes look at rest: per eye, the median of its iris positions
    (:func:`~aamclone.landmarks.iris_positions`, along the corner line) over the last
    ``frames`` frames where it was found, drawn towards ``prior`` (2, 2) (its model's, see
    :func:`rest_irises`) as if it were ``weight`` frames more, so that the first frames are
    not their own rest (lp_d3 looks aside in her first second).

    The origin a photo's irises turn from (see :data:`~aamclone.render.IRIS_TURN`): a
    driver's own typical gaze, not an absolute one (the iris finder reads a frontal gaze up to
    0.1 eye widths apart between people); over a long window, so that a look aside of a few
    seconds stays one."""

    def __init__(self, prior: np.ndarray | None = None, frames: int = 300,
                 weight: int = 30) -> None:
        self._seen = [deque(maxlen=frames), deque(maxlen=frames)]
        self._prior = None if prior is None else np.asarray(prior, dtype=np.float64)[:, 0]
        self._weight = float(weight)

    def update(self, irises: np.ndarray | None) -> np.ndarray | None:
        """Add a frame's ``irises`` (2, 2) (None or NaN: not found); the rest ``(2, 2)`` (its
        y NaN; an eye neither found nor with a prior NaN), None when neither eye has one."""
        if irises is not None:
            for eye in (0, 1):
                if np.isfinite(irises[eye, 0]):
                    self._seen[eye].append(float(irises[eye, 0]))
        rest = np.full((2, 2), np.nan)
        for eye in (0, 1):
            seen = self._seen[eye]
            prior = np.nan if self._prior is None else self._prior[eye]
            if seen and np.isfinite(prior):
                n = len(seen)
                rest[eye, 0] = (n * float(np.median(seen)) + self._weight * prior) \
                    / (n + self._weight)
            elif seen:
                rest[eye, 0] = float(np.median(seen))
            else:
                rest[eye, 0] = prior
        return rest if np.isfinite(rest[:, 0]).any() else None


def rest_irises(model: AAM) -> np.ndarray | None:
    """Where ``model``'s person looks at rest, ``(2, 2)`` as
    :func:`~aamclone.landmarks.iris_positions` gives it: the median over its exemplars (its
    portrait's without them; NaN for an eye never found), None for a model that is not iBUG
    68 or has neither."""
    if not is_ibug68(model.n_points):
        return None
    if model.exemplars is not None and len(model.exemplars):
        ex = model.exemplars
        found = np.array([iris_positions(im, p) for im, p in zip(ex.images, ex.points,
                                                                   strict=True)])
    elif model.portrait is not None:
        found = iris_positions(*model.portrait)[None]
    else:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an eye never found: NaN
        return np.nanmedian(found, axis=0)


def _done(value) -> Future:
    f: Future = Future()
    f.set_result(value)
    return f
