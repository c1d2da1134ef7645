"""Rendering: model sheets and contact sheets, and (for cloning) faces composited into frames.

Convention: RGB uint8 images; points ``(n, 2)`` float ``(x, y)`` pixels, ``(0, 0)`` at the centre of
the top-left pixel.
"""

from ._blend import alpha_blend, feather_mask
from ._choice import SOURCE_MOUTH, SWITCH_MARGIN, ExemplarChoice, RegionCandidates
from ._composite import RENDERERS, TargetScene
from ._person import (
    MATTE_VERSION,
    background_plate,
    beside_and_above_head,
    head_outline,
    person_matte,
)
from ._sheet import contact_sheet, draw_mesh, grid, label_tile, model_sheet
from ._texture import (
    IRIS_TURN,
    LIP_REACH,
    DrivingFrame,
    RealTexture,
    driving_mouth_polygon,
    eye_whites,
    mouth_gain,
)

__all__ = [
    "IRIS_TURN",
    "LIP_REACH",
    "MATTE_VERSION",
    "RENDERERS",
    "SOURCE_MOUTH",
    "SWITCH_MARGIN",
    "DrivingFrame",
    "ExemplarChoice",
    "RealTexture",
    "RegionCandidates",
    "TargetScene",
    "alpha_blend",
    "mouth_gain",
    "background_plate",
    "beside_and_above_head",
    "contact_sheet",
    "draw_mesh",
    "driving_mouth_polygon",
    "eye_whites",
    "feather_mask",
    "grid",
    "head_outline",
    "label_tile",
    "model_sheet",
    "person_matte",
]
