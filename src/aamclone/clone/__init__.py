"""Expression cloning, the maths: parameter mapping between models (Eq. 3), residual recovery
(Eq. 4), substitution (the paper's Figure 4 A), mouth and lid gains, lids and brows from the
driver's landmarks, head motion transfer, the one-person test. The session that runs them on
video is :mod:`aamclone.session`; the evaluation of rendered clones and self-reenactment are
:mod:`aamclone.evaluate`.

Convention: model shapes are ``(n, 2)`` float ``(x, y)`` in reference-frame pixels; a pose is a
``(2, 3)`` similarity from reference-frame to image pixels; images are RGB uint8.
"""

from ..model import similarity_about  # re-exported: the head-motion helpers' own
from ._aspect import MOUTH_ASPECT, MouthAspect
from ._brows import BrowTransfer, brow_heights, with_brow_heights
from ._identity import DLIB_SAME_PERSON, ONE_PERSON, one_person, portrait_distance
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
from ._philtrum import PhiltrumHold, philtrum_height
from ._regions import GAIN_REGIONS_68, OPENING_REGIONS_68, vertex_gains

__all__ = [
    "DLIB_SAME_PERSON",
    "GAIN_REGIONS_68",
    "ONE_PERSON",
    "OPENING_REGIONS_68",
    "METHODS",
    "MOUTH_ASPECT",
    "MOUTH_SIZE_GAIN",
    "REFERENCES",
    "BrowTransfer",
    "HeadMotion",
    "Mapping",
    "MouthAspect",
    "LidTransfer",
    "PhiltrumHold",
    "philtrum_height",
    "brow_heights",
    "lid_heights",
    "with_brow_heights",
    "with_lid_heights",
    "check_compatible",
    "shut_mouth_width",
    "one_person",
    "portrait_distance",
    "similarity_about",
    "vertex_gains",
]
