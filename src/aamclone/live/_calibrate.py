"""Calibration for a new face: a few seconds of prompted expressions become the person's model.

A person at a webcam has no model of themselves. :class:`Calibration` walks them through
:data:`PROMPTS` (neutral, smile, open mouth, raised brows, blink, a small head turn), keeps the
frames, and builds the model from them as ``aamclone build`` would (the same frame choice), on
the reference frame the targets share. The model is cached (:func:`cached_model_path`) and
reused by the next session; a page or the terminal can rebuild it.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._cache import user_cache
from ..errors import AamcloneError
from ..model import AAM, load_aam
from ..training import build_from_media, canonical_frame, save_model
from ..video import FrameList, open_frames

__all__ = [
    "PROMPTS", "Calibration", "Prompt", "cached_model_path", "calibrate_camera", "load_cached",
]


@dataclass(frozen=True)
class Prompt:
    key: str
    text: str
    seconds: float


#: What the person is asked to do, in order, and for how long (about 13 s in all).
PROMPTS: tuple[Prompt, ...] = (
    Prompt("neutral", "Look at the camera with a relaxed, neutral face", 2.5),
    Prompt("smile", "Smile broadly", 2.0),
    Prompt("open", "Open your mouth wide, as if saying 'ah'", 2.0),
    Prompt("brows", "Raise your eyebrows", 2.0),
    Prompt("blink", "Blink slowly a few times", 1.5),
    Prompt("turn", "Turn your head a little left, then right", 2.0),
    Prompt("talk", "Say a few words: 'one, two, three, four'", 1.5),
)

#: Frames kept per second of calibration (a model needs 15-20 chosen from many).
KEEP_FPS = 10.0


def cached_model_path(name: str = "source", cache_dir: str | os.PathLike | None = None) -> Path:
    """Where a calibrated model is kept: ``$AAMCLONE_CACHE`` or ``~/.cache/aamclone``, under
    ``live/NAME.aam``."""
    base = Path(cache_dir) if cache_dir else user_cache()
    return base / "live" / f"{name}.aam"


class Calibration:
    """Collect prompted frames of a face, then build its model.

    Feed every camera frame to :meth:`add` with its time; it returns the prompt to show (None
    when the prompts are over). Then :meth:`build`.
    """

    def __init__(self, prompts: tuple[Prompt, ...] = PROMPTS, keep_fps: float = KEEP_FPS) -> None:
        self.prompts = prompts
        self.total_s = float(sum(p.seconds for p in prompts))
        self.keep_period = 1.0 / keep_fps
        self.images: list[np.ndarray] = []
        self._t0: float | None = None
        self._last_kept = -1e9

    def prompt_at(self, elapsed: float) -> Prompt | None:
        t = 0.0
        for p in self.prompts:
            t += p.seconds
            if elapsed < t:
                return p
        return None

    def add(self, image: np.ndarray, time_s: float | None = None) -> Prompt | None:
        """Keep ``image`` (at most ``keep_fps`` a second); the prompt now, None when done."""
        now = time.monotonic() if time_s is None else float(time_s)
        if self._t0 is None:
            self._t0 = now
        elapsed = now - self._t0
        prompt = self.prompt_at(elapsed)
        if prompt is None:
            return None
        if now - self._last_kept >= self.keep_period:
            if self.images and image.shape != self.images[0].shape:
                raise AamcloneError("calibration: the camera's frame size changed")
            self.images.append(np.ascontiguousarray(image))
            self._last_kept = now
        return prompt

    def progress(self, time_s: float | None = None) -> float:
        """Share of the prompts done, 0..1."""
        if self._t0 is None:
            return 0.0
        now = time.monotonic() if time_s is None else float(time_s)
        return float(min(1.0, (now - self._t0) / self.total_s))

    def build(self, save_to: str | os.PathLike | None = None,
              on_frame: Callable[[int, int | None], None] | None = None,
              name: str = "camera calibration") -> AAM:
        """Build the model from the kept frames (raises AamcloneError with what was wrong),
        saved to ``save_to`` if given."""
        if len(self.images) < 5:
            raise AamcloneError(f"{name}: only {len(self.images)} frames were captured; keep "
                                "the face in view of the camera for the whole calibration")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model, _, _ = build_from_media(FrameList(self.images, fps=1.0 / self.keep_period,
                                                     name=name),
                                           frame=canonical_frame(), on_frame=on_frame)
        model.info["calibration"] = {"frames": len(self.images),
                                     "prompts": [p.key for p in self.prompts]}
        if save_to is not None:
            model = save_model(model, save_to)
        return model


def load_cached(path: Path) -> AAM | None:
    """The cached model at ``path``, or None if there is none (a broken one is reported)."""
    if not path.exists():
        return None
    try:
        return load_aam(path)
    except AamcloneError as exc:
        warnings.warn(f"{path}: the cached model cannot be used ({exc}); calibrating anew",
                      stacklevel=2)
        return None


def calibrate_camera(camera: int | str, save_to: str | os.PathLike | None = None,
                     say: Callable[[str], None] = print) -> AAM:
    """Calibrate from a camera in a terminal: ``say`` each prompt, collect, build, save."""
    calibration = Calibration()
    say(f"calibrating camera {camera}: about {calibration.total_s:.0f} s; follow the prompts")
    with open_frames(camera) as frames:
        shown = None
        for frame in frames:
            prompt = calibration.add(frame.image, frame.time_s)
            if prompt is None:
                break
            if prompt is not shown:
                say(f"  {prompt.text} ({prompt.seconds:g} s)")
                shown = prompt
    say(f"building the model from {len(calibration.images)} frames")
    return calibration.build(save_to, name=f"camera {camera} calibration")
