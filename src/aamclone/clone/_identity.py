"""Whether two models are of one person, from dlib's face embeddings of their portraits.

The mapping's reference (see :meth:`~aamclone.clone.Mapping.between`) depends on it: between
two models of one person, every difference of their mean shapes is expression or pose, which
the source's displacements are to be measured from; between two people, most of it is the
target's own face shape, which they are not.
"""

from __future__ import annotations

import threading
import weakref

import numpy as np

from ..model import AAM

__all__ = ["DLIB_SAME_PERSON", "ONE_PERSON", "one_person", "portrait_distance"]

#: dlib's face-verification threshold on the embedding distance.
DLIB_SAME_PERSON = 0.6
#: Portrait embedding distances at and under which two models count as one person (weight 1)
#: and at and over which as two (weight 0), linear in between. On the shared clips, a
#: person's portrait against a frame of the same clip: 0.07-0.54 (median 0.25); portraits of
#: different people: 0.55 and over (median 0.83).
ONE_PERSON = (0.4, DLIB_SAME_PERSON)

_lock = threading.Lock()
# id(portrait image) -> its embedding; an entry goes when its image does (so ids stay unique,
# and a long-running process does not keep every portrait it has seen).
_embeddings: dict[int, np.ndarray] = {}


def _embedding(model: AAM) -> np.ndarray | None:
    from ..landmarks import DEFAULT_LANDMARKER, default_embedder, is_ibug68

    if model.portrait is None or not is_ibug68(model.n_points):
        return None
    cached = (model.portrait_cache or {}).get("embedding")
    if cached is not None and model.info.get("embedder") == DEFAULT_LANDMARKER:
        return cached  # made when the model was saved (training.save_model)
    image, points = model.portrait
    key = id(image)
    with _lock:
        hit = _embeddings.get(key)
    if hit is not None:
        return hit
    found = np.asarray(default_embedder().embedding(image, points), dtype=np.float64)
    with _lock:
        if key not in _embeddings:
            _embeddings[key] = found
            weakref.finalize(image, _embeddings.pop, key, None)
    return found


def portrait_distance(a: AAM, b: AAM) -> float:
    """dlib's embedding distance between the two models' portraits (NaN without portraits or
    for other landmark schemes than iBUG 68); about 0.1 s a model the first time."""
    if a is b:
        return 0.0
    ea, eb = _embedding(a), _embedding(b)
    if ea is None or eb is None:
        return float("nan")
    return float(np.linalg.norm(ea - eb))


def one_person(a: AAM, b: AAM) -> float:
    """How surely the two models are of one person: 1 at portrait distances up to
    ``ONE_PERSON[0]``, 0 from ``ONE_PERSON[1]`` on (and without portraits), linear between."""
    d = portrait_distance(a, b)
    if not np.isfinite(d):
        return 0.0
    lo, hi = ONE_PERSON
    return float(np.clip((hi - d) / (hi - lo), 0.0, 1.0))
