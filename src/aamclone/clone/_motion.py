"""Head motion transfer: the source's pose change, optionally damped, applied to the target.

Boker et al. (the videoconference experiments cited in Section 6) damped the head motion of the
avatar; here ``follow`` interpolates between a still head (0) and the full source motion (1):
damping by a factor d is ``follow = 1 - d``.

Convention: a pose is a ``(2, 3)`` similarity from reference-frame pixels to image pixels (as in
:class:`~aamclone.model.AAMParams`). The motion is measured in the *shared reference frame*
(source and target models have one), i.e. in units of face size, so it transfers between images
and videos of different sizes.
"""

from __future__ import annotations

import numpy as np

from ..model import compose, invert_similarity, similarity_about

__all__ = ["HeadMotion"]


class HeadMotion:
    """The source's pose relative to its first tracked frame, followed in part, for a target.

    Parameters
    ----------
    centre : (2,) array
        The point of the reference frame that scale and rotation act about, e.g. the centroid
        of the shared frame's mesh (``frame.points.mean(axis=0)``); with it, a partly followed
        rotation does not swing the face around the frame's corner.
    follow : float in [0, 1]
        0: the target's head stays still; 1: it follows the source fully. Scale
        (``1 + f (s - 1)``), angle (``f θ``) and shift (``f τ``) are interpolated.
    reference : (2, 3) array, optional
        The source pose of the first frame; by default the first pose given to
        :meth:`relative` becomes the reference.

    Examples
    --------
    >>> motion = HeadMotion(frame.points.mean(axis=0), follow=0.5)   # doctest: +SKIP
    >>> pose = motion.target_pose(tracked.pose, scene.pose)     # doctest: +SKIP
    """

    def __init__(
        self, centre: np.ndarray, follow: float = 1.0, reference: np.ndarray | None = None
    ) -> None:
        if not 0.0 <= follow <= 1.0:
            raise ValueError(f"follow must be in [0, 1], got {follow}")
        self.centre = np.asarray(centre, dtype=np.float64).reshape(2)
        self.follow = float(follow)
        self._inv_ref: np.ndarray | None = None
        if reference is not None:
            self.reset(reference)

    def reset(self, reference: np.ndarray | None = None) -> None:
        """Forget the reference pose (the next pose becomes it), or set it to ``reference``."""
        self._inv_ref = None if reference is None else invert_similarity(np.asarray(reference))

    def relative(self, source_pose: np.ndarray) -> np.ndarray:
        """The followed motion ``D`` (2, 3), frame -> frame, with ``source_pose ≈ ref ∘ D``.

        ``D`` is the source's head motion expressed in the reference frame (face units): its
        translation is in frame pixels, i.e. relative to face size.
        """
        source_pose = np.asarray(source_pose, dtype=np.float64)
        if self._inv_ref is None:
            self._inv_ref = invert_similarity(source_pose)
        d = compose(self._inv_ref, source_pose)
        if self.follow == 1.0:
            return d
        lin = d[:, :2]
        scale = float(np.hypot(lin[0, 0], lin[1, 0]))
        angle = float(np.arctan2(lin[1, 0], lin[0, 0]))
        # D(x) = c + L (x - c) + shift  =>  shift = L c + t - c
        shift = lin @ self.centre + d[:, 2] - self.centre
        f = self.follow
        return similarity_about(self.centre, 1.0 + f * (scale - 1.0), f * angle, f * shift)

    def target_pose(self, source_pose: np.ndarray, target_pose: np.ndarray) -> np.ndarray:
        """The target's pose for this frame: ``target_pose`` moved by :meth:`relative`."""
        return compose(np.asarray(target_pose, dtype=np.float64), self.relative(source_pose))
