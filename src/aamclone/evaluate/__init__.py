"""Evaluation of clones, measured on the rendered frames with the dlib landmarker and face
embedding, not from model parameters.

- :func:`evaluate_clone`: expression transfer (per-feature correlation and amplitude ratio of
  :data:`FEATURES` and gaze), identity and sharpness of one clone against its source and the
  target's real frames (``aamclone evaluate``).
- :func:`evaluate_pair`, :func:`format_matrix`, :func:`matrix_sheet`: a matrix of sources cloned
  onto targets (``aamclone evaluate --matrix``).
- :func:`photo_ground_truth`: one-shot targets driven to another person's smile, compared with
  the person's own real smile (``aamclone evaluate --photo-pairs``).
- :func:`self_reenactment`: a clone of a person's own clip compared with the real frames that
  drove it (``aamclone reenact``).

Convention: images are RGB uint8 ``(H, W, 3)``; landmarks are iBUG 68 ``(68, 2)`` float
``(x, y)`` pixels.
"""

from ._cross import (
    PairEvaluation,
    clone_frames,
    evaluate_pair,
    format_matrix,
    matrix_sheet,
    mouth_shape,
    source_retest,
)
from ._evaluate import (
    FEATURES,
    GAZE,
    CloneEvaluation,
    FaceMemo,
    FeatureAgreement,
    evaluate_clone,
    face_features,
    face_gaze,
    face_hull_sharpness,
    format_evaluation,
    pick_expression_frames,
    target_real_frames,
)
from ._photo import PhotoTruth, format_photo_truth, photo_ground_truth, photo_pairs
from ._reenact import (
    ReenactmentResult,
    align_face,
    face_mask,
    face_ssim,
    format_reenactment,
    second_difference,
    self_reenactment,
)

__all__ = [
    "FEATURES",
    "GAZE",
    "CloneEvaluation",
    "FaceMemo",
    "FeatureAgreement",
    "PairEvaluation",
    "PhotoTruth",
    "ReenactmentResult",
    "align_face",
    "clone_frames",
    "evaluate_clone",
    "evaluate_pair",
    "face_features",
    "face_gaze",
    "face_hull_sharpness",
    "face_mask",
    "face_ssim",
    "format_evaluation",
    "format_matrix",
    "format_photo_truth",
    "format_reenactment",
    "matrix_sheet",
    "mouth_shape",
    "photo_ground_truth",
    "photo_pairs",
    "pick_expression_frames",
    "second_difference",
    "self_reenactment",
    "source_retest",
    "target_real_frames",
]
