"""Collecting training data: images with hand-placed landmark files."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import LandmarkFileError, MediaError, TrainingDataError
from ..landmarks import find_landmark_file, read_landmarks
from ..video import IMAGE_SUFFIXES, image_size, read_image


def list_images(inputs: list[str | os.PathLike]) -> list[Path]:
    """Image files named by ``inputs`` (files or folders, folders listed sorted by name)."""
    out: list[Path] = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise MediaError(f"{path}: folder has no images ({', '.join(IMAGE_SUFFIXES)})")
            out.extend(found)
        elif path.is_file():
            out.append(path)
        else:
            raise MediaError(f"{path}: no such file or folder")
    return out


def load_labelled(
    inputs: list[str | os.PathLike], landmarks: str | os.PathLike
) -> tuple[list[np.ndarray], list[np.ndarray], list[Path]]:
    """Images and their landmark files, matched by file name.

    Images without a landmark file are skipped (and named in the error if none is left); every
    landmark file must have the same number of points.

    Returns
    -------
    images : list of (H, W, 3) RGB uint8
    shapes : list of (n, 2) float pixel arrays
    paths : list of the image paths used
    """
    images, shapes, used, unmatched = [], [], [], []
    for path in list_images(inputs):
        lm = find_landmark_file(path, landmarks)
        if lm is None:
            unmatched.append(path.name)
            continue
        pts = read_landmarks(lm, image_size=image_size(path))
        if shapes and len(pts) != len(shapes[0]):
            raise LandmarkFileError(
                f"{lm}: has {len(pts)} points, {used[0].name}'s landmarks have {len(shapes[0])}"
            )
        images.append(read_image(path))
        shapes.append(pts)
        used.append(path)
    if not images:
        raise TrainingDataError(
            f"no image has a landmark file in {landmarks} "
            f"(looked for {', '.join(unmatched[:3])}{'...' if len(unmatched) > 3 else ''})"
        )
    return images, shapes, used
