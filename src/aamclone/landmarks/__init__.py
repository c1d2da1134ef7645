"""Landmarks: files, the iBUG 68-point scheme, and automatic landmarking.

Files (``read_landmarks``, ``write_landmarks``, ``find_landmark_file``): iBUG ``.pts``, IMM/AAM-API
``.asf``, Psychomorph ``.tem`` and menpo ``.ljson``, converted to the package convention
(``(n, 2)`` float64 ``(x, y)`` pixels, ``(0, 0)`` at the centre of the top-left pixel).

Scheme: ``IBUG68_REGIONS``, ``interocular_distance``, and ``ibug68_reference()`` -- a canonical
mean frontal shape with a fixed triangulation that keeps the eyes and the inner mouth separate.

Gaze: ``iris_positions`` and ``gaze`` find the irises in an image between a face's eye landmarks.

Automatic: the ``Landmarker`` interface, ``DlibLandmarker`` (HOG detector + 68-point predictor +
128-d face embedding), ``get_landmarker(name)``.
"""

from ._dlib import DlibLandmarker
from ._gaze import gaze, iris_positions
from ._ibug68 import (
    IBUG68_CONSTRAINT_POLYGONS,
    IBUG68_EYE_LIDS,
    IBUG68_INNER_LIP_PAIRS,
    IBUG68_INNER_REGIONS,
    IBUG68_OUTLINE,
    IBUG68_REGIONS,
    eye_centres,
    eye_opening,
    eye_openings,
    face_axes,
    ibug68_reference,
    interocular_distance,
    is_ibug68,
    mouth_opening,
    mouth_opening_and_width,
    mouth_width,
    polygon_area,
    triangulation_problems,
)
from ._io import LANDMARK_SUFFIXES, find_landmark_file, read_landmarks, write_landmarks
from ._landmarker import (
    DEFAULT_LANDMARKER,
    Box,
    Embedder,
    Landmarker,
    Landmarks,
    available_landmarkers,
    default_embedder,
    default_landmarker,
    get_landmarker,
    register_landmarker,
)

__all__ = [
    "DEFAULT_LANDMARKER",
    "Embedder",
    "default_embedder",
    "default_landmarker",
    "IBUG68_CONSTRAINT_POLYGONS",
    "IBUG68_EYE_LIDS",
    "IBUG68_INNER_LIP_PAIRS",
    "IBUG68_INNER_REGIONS",
    "IBUG68_OUTLINE",
    "IBUG68_REGIONS",
    "LANDMARK_SUFFIXES",
    "Box",
    "DlibLandmarker",
    "Landmarker",
    "Landmarks",
    "available_landmarkers",
    "eye_centres",
    "eye_opening",
    "eye_openings",
    "face_axes",
    "find_landmark_file",
    "gaze",
    "get_landmarker",
    "ibug68_reference",
    "interocular_distance",
    "is_ibug68",
    "iris_positions",
    "mouth_opening",
    "mouth_opening_and_width",
    "mouth_width",
    "polygon_area",
    "read_landmarks",
    "register_landmarker",
    "triangulation_problems",
    "write_landmarks",
]
