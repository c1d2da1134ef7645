"""A target's model from whatever names it: a saved model, one photo, a video or a folder."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from ..errors import AamcloneError
from ..model import AAM, load_aam
from ..warp import ReferenceFrame
from ._oneshot import is_photo, one_shot_from_file
from ._select import build_from_media


def model_from(path: str | os.PathLike, frame: ReferenceFrame | None = None,
               on_frame: Callable[[int, int | None], None] | None = None) -> AAM:
    """Load ``path`` (an ``.aam``), or build its model: one-shot from a photo, else from the
    video or folder of photos with :func:`build_from_media`.

    Built models share ``frame`` (default: the canonical frame); a loaded one is returned as it
    is (check it against its source with :func:`~aamclone.clone.check_compatible`).
    ``on_frame(count, total)`` reports a build's landmarking.
    """
    path = Path(path)
    if path.suffix.lower() == ".aam":
        return load_aam(path)
    if is_photo(path):
        return one_shot_from_file(path, frame=frame)
    if not path.exists():
        raise AamcloneError(f"{path}: no such target (give an .aam, video, folder or photo)")
    model, _, _ = build_from_media(path, frame=frame, on_frame=on_frame)
    return model
