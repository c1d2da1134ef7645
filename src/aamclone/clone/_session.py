"""The live loop: track the source, map each frame onto every target, composite the targets.

Convention: frames are RGB uint8 ``(H, W, 3)``; points ``(n, 2)`` float ``(x, y)`` pixels.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..errors import AamcloneError
from ..model import AAM
from ..render import TargetScene
from ._mapping import Mapping
from ._motion import HeadMotion


@dataclass
class Target:
    """One cloning target: its model, the mapping onto it and the scene it is composited into."""

    name: str
    model: AAM
    mapping: Mapping
    scene: TargetScene
    motion: HeadMotion | None
    last: np.ndarray = field(repr=False)  # the last composite (held while the source is lost)


@dataclass
class CloneFrame:
    """What one source frame produced."""

    status: str
    source_points: np.ndarray
    p: np.ndarray | None
    lam: np.ndarray | None
    outputs: list[np.ndarray]
    track_ms: float
    pose: np.ndarray | None = None
    image: np.ndarray | None = field(default=None, repr=False)  # the source frame itself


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
    method : {"substitute", "map", "map-residual"}
    k : float or None
        Hold mapped parameters within ``±k σ`` of the target's training data (None: no limit).
    ellipsoid : bool
        Ellipsoidal (Mahalanobis) limit instead of a per-parameter box.
    residual_weight : float
        Weight of Eq. 4's residuals for ``map-residual``.
    gain, region_gains, appearance_gain :
        Exaggerate (> 1) or attenuate (< 1) the expression, globally or per region.
    head_motion : float or None
        How much of the source's head motion (relative to its first tracked frame) the targets
        follow: 1 fully, 0.5 damped, None or 0 a still head.
    workers : int, optional
        Threads that render the targets (default: one per core, at most one per target; 0
        renders on the calling thread). The rendering kernels release the GIL, and each target
        has its own buffers.
    renderer : {"texture", "aam"}
        How the targets' faces are drawn (see :class:`~aamclone.render.TargetScene`): from the
        target's real pixels and exemplars (default) or the paper's ``A0 + A lam``.
    appearance_detail : float
        With the texture renderer, the weight of the appearance model's change added to the
        real pixels (see :class:`~aamclone.render.TargetScene`).
    background : {"still", "warp"}
        Whether the person moves over a still background or the whole frame is warped.
    """

    def __init__(
        self,
        source: AAM,
        targets: list[tuple[str, AAM]],
        tracker,
        method: str = "map-residual",
        *,
        k: float | None = 3.0,
        ellipsoid: bool = False,
        residual_weight: float = 1.0,
        gain: float = 1.0,
        region_gains: dict[str, float] | None = None,
        appearance_gain: float = 1.0,
        head_motion: float | None = 1.0,
        workers: int | None = None,
        renderer: str = "texture",
        appearance_detail: float = 1.0,
        background: str = "still",
    ) -> None:
        self.source = source
        self.tracker = tracker
        self.targets: list[Target] = []
        for name, model in targets:
            if model.portrait is None:
                raise AamcloneError(
                    f"target {name}: the model has no portrait frame to composite into; "
                    "rebuild it with this version of aamclone"
                )
            mapping = Mapping.between(
                source,
                model,
                method,
                residual_weight=residual_weight,
                k=k,
                ellipsoid=ellipsoid,
                gain=gain,
                region_gains=region_gains,
                appearance_gain=appearance_gain,
            )
            image, points = model.portrait
            scene = TargetScene.from_image(
                model, image, points, appearance_model=mapping.appearance_model,
                renderer=renderer, appearance_detail=appearance_detail, background=background,
            )
            motion = None
            if head_motion:
                motion = HeadMotion(source.frame.points.mean(axis=0), damping=head_motion)
            self.targets.append(Target(name, model, mapping, scene, motion, scene.image.copy()))
        if workers is None:
            workers = max(1, min(os.cpu_count() or 1, len(self.targets)))
        # Even one worker helps: it renders frame i while the caller tracks frame i + 1.
        self._pool = ThreadPoolExecutor(workers) if workers > 0 else None

    def close(self) -> None:
        """Stop the rendering threads."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> CloneSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _render(self, t: Target, frame: CloneFrame) -> np.ndarray:
        shape, lam_t = t.mapping.apply(frame.p, frame.lam)
        target_pose = (None if t.motion is None
                       else t.motion.target_pose(frame.pose, t.scene.pose))
        source = None if frame.image is None else (frame.image, frame.source_points)
        return t.scene.render(shape, lam_t, target_pose, out=t.last, source=source)

    def analyse(self, image: np.ndarray, time_s: float | None = None) -> CloneFrame:
        """Track ``image`` and compute the source's parameters (nothing is rendered yet)."""
        res = self.tracker.track(image, time_s)
        if res.status == "lost":
            return CloneFrame(res.status, res.points, None, None, [], res.fit_ms)
        # The source's parameters in the source model (pose apart), and its RGB appearance.
        pose, p = self.source.shape_model.fit(res.points, iterations=2)
        lam = self.source.appearance_model.project(self.source.sample(image, res.points))
        return CloneFrame(res.status, res.points, p, lam, [], res.fit_ms, pose, image)

    def render(self, frame: CloneFrame) -> list[Future]:
        """Start rendering every target for an analysed frame; futures of the output frames.

        The outputs are the targets' own buffers: consume (copy or encode) them before the
        next :meth:`render`. Lost frames give each target's last output again.
        """
        if frame.p is None:
            return [_done(t.last) for t in self.targets]
        if self._pool is None:
            return [_done(self._render(t, frame)) for t in self.targets]
        return [self._pool.submit(self._render, t, frame) for t in self.targets]

    def process(self, image: np.ndarray, time_s: float | None = None) -> CloneFrame:
        """Track ``image`` and render every target (:meth:`analyse` then :meth:`render`)."""
        frame = self.analyse(image, time_s)
        frame.outputs = [f.result() for f in self.render(frame)]
        return frame

    def stream(self, frames) -> Iterator[tuple[object, CloneFrame]]:
        """Clone a stream of :class:`~aamclone.video.Frame`, overlapping work across frames.

        While the targets of frame ``i`` render in the worker threads, frame ``i + 1`` is
        tracked on the calling thread. Yields ``(frame, result)`` in order; ``result.outputs``
        are valid until the next item is requested.
        """
        pending = None
        with single_threaded_libraries():
            for item in frames:
                analysed = self.analyse(item.image, item.time_s)
                if pending is not None:
                    prev_item, prev, futures = pending
                    prev.outputs = [f.result() for f in futures]
                    yield prev_item, prev
                pending = (item, analysed, self.render(analysed))
            if pending is not None:
                prev_item, prev, futures = pending
                prev.outputs = [f.result() for f in futures]
                yield prev_item, prev


def _done(value) -> Future:
    f: Future = Future()
    f.set_result(value)
    return f


@contextlib.contextmanager
def single_threaded_libraries():
    """Keep BLAS and OpenCV on one thread each while the session's own threads run.

    BLAS's spinning worker threads and OpenCV's pool would take the cores that the rendering
    threads need (measured on 2 cores, 6 targets: 33 -> 27 ms a frame for BLAS alone).
    """
    import cv2
    from threadpoolctl import threadpool_limits

    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        cv2.setNumThreads(cv_threads)
