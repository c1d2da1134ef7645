"""Expression cloning: parameter mapping between models (Eq. 3), residual recovery (Eq. 4),
substitution (the paper's Figure 4 A), head motion transfer, evaluation of rendered clones and
self-reenactment.

Convention: model shapes are ``(n, 2)`` float ``(x, y)`` in reference-frame pixels; a pose is a
``(2, 3)`` similarity from reference-frame to image pixels; images are RGB uint8.
"""

from .._threads import HelpingPool  # the sessions' rendering pool
from ..model import similarity_about  # re-exported: the head-motion helpers' own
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
from ._identity import ONE_PERSON, one_person, portrait_distance
from ._lids import LidTransfer, lid_heights, with_lid_heights
from ._mapping import (
    METHODS,
    MOUTH_SIZE_GAIN,
    REFERENCES,
    Mapping,
    check_compatible,
    shut_mouth_width,
)
from ._motion import HeadMotion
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
from ._regions import GAIN_REGIONS_68, OPENING_REGIONS_68, vertex_gains
from ._session import (
    POSE_SMOOTHING,
    CloneFrame,
    CloneSession,
    Target,
    single_threaded_libraries,
)
from ._tracking_process import TrackingProcess, TrackingProcessError, can_fork

__all__ = [
    "HelpingPool",
    "FEATURES",
    "GAZE",
    "GAIN_REGIONS_68",
    "ONE_PERSON",
    "OPENING_REGIONS_68",
    "METHODS",
    "MOUTH_SIZE_GAIN",
    "REFERENCES",
    "CloneEvaluation",
    "FaceMemo",
    "PairEvaluation",
    "clone_frames",
    "evaluate_pair",
    "format_matrix",
    "matrix_sheet",
    "mouth_shape",
    "source_retest",
    "CloneFrame",
    "CloneSession",
    "POSE_SMOOTHING",
    "FeatureAgreement",
    "HeadMotion",
    "ReenactmentResult",
    "Mapping",
    "LidTransfer",
    "lid_heights",
    "with_lid_heights",
    "PhotoTruth",
    "Target",
    "TrackingProcess",
    "TrackingProcessError",
    "align_face",
    "can_fork",
    "check_compatible",
    "shut_mouth_width",
    "one_person",
    "portrait_distance",
    "evaluate_clone",
    "face_features",
    "face_gaze",
    "face_hull_sharpness",
    "face_mask",
    "face_ssim",
    "format_evaluation",
    "format_photo_truth",
    "format_reenactment",
    "photo_ground_truth",
    "photo_pairs",
    "pick_expression_frames",
    "second_difference",
    "self_reenactment",
    "similarity_about",
    "single_threaded_libraries",
    "target_real_frames",
    "vertex_gains",
]
