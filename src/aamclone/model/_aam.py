"""The Active Appearance Model: shape model + appearance model + reference frame.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the
centre of the top-left pixel. Images are RGB uint8 ``(H, W, 3)`` or grey ``(H, W)``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import TrainingDataError
from ..warp import ReferenceFrame, render_from_frame, warp_to_frame
from ._appearance import AppearanceModel, build_appearance_model
from ._exemplars import Exemplars, build_exemplars
from ._procrustes import apply_transform, fit_similarity, generalized_procrustes
from ._shape import ShapeModel, build_shape_model

#: Fewer training images than this give a warning (the paper uses 15-20 per person).
RECOMMENDED_MIN_IMAGES = 15
#: Fewer than this cannot make a useful model.
MIN_IMAGES = 3


@dataclass(frozen=True)
class AAMParams:
    """A face described by a model: pose, shape parameters ``p`` and appearance parameters ``lam``.

    ``pose`` (2, 3) is the similarity from reference-frame to image coordinates.
    """

    pose: np.ndarray
    p: np.ndarray
    lam: np.ndarray


#: The portrait cache's entries: name -> what it is. ``matte``: the person's matte over the
#: portrait, (H, W) uint8 (:func:`~aamclone.render.person_matte`: GrabCut, 0.2 s); ``plate``:
#: the portrait with the person inpainted away, (H, W, 3) uint8 (0.1 s); ``embedding``: the
#: portrait's face descriptor by ``info["embedder"]``, (d,) float64 (0.1 s).
PORTRAIT_CACHE = ("matte", "plate", "embedding")


def portrait_cache_problem(cache: dict, portrait) -> str | None:
    """What is wrong with a portrait cache for this portrait (None: nothing)."""
    unknown = set(cache) - set(PORTRAIT_CACHE)
    if unknown:
        return f"unknown portrait cache entries {sorted(unknown)}"
    if portrait is None:
        return "a portrait cache without a portrait"
    h, w = portrait[0].shape[:2]
    matte, plate, emb = (cache.get(k) for k in PORTRAIT_CACHE)
    if matte is not None and (matte.dtype != np.uint8 or matte.shape != (h, w)):
        return f"the portrait's matte is {matte.dtype} {matte.shape}, not uint8 {(h, w)}"
    if plate is not None and (plate.dtype != np.uint8 or plate.shape != portrait[0].shape):
        return (f"the portrait's background plate is {plate.dtype} {plate.shape}, not uint8 "
                f"{portrait[0].shape}")
    if emb is not None and (emb.ndim != 1 or emb.dtype.kind != "f"
                            or not np.all(np.isfinite(emb))):
        return "the portrait's embedding is not a finite vector"
    return None


@dataclass(frozen=True, eq=False)
class AAM:
    """A person-specific Active Appearance Model (Section 2 of the paper).

    Attributes
    ----------
    frame : ReferenceFrame
        The base mesh and its pixels; appearance vectors live on ``frame.pixels``.
    shape_model : ShapeModel
        Eq. 1, in reference-frame coordinates.
    appearance_model : AppearanceModel
        Eq. 2, over the frame's pixels.
    scheme : str
        Landmark scheme, e.g. ``"ibug68"``; models can only be mapped within one scheme.
    info : dict
        How the model was built (JSON-serialisable).
    portrait : (image, points) or None
        One real training image (RGB uint8) with its landmarks: the training image nearest the
        base shape. Cloning composites this person's rendered face into it.
    exemplars : Exemplars or None
        The training frames' real textures at native resolution (the renderer takes the mouth
        and eyes of a clone from them).
    portrait_cache : dict or None
        What every session would compute again from the portrait, computed once when the
        model is saved (``training.save_model``; see :data:`PORTRAIT_CACHE`); any of it may be
        missing (older files, models built for one run), and then it is computed when needed.
    """

    frame: ReferenceFrame
    shape_model: ShapeModel
    appearance_model: AppearanceModel
    scheme: str = "custom"
    info: dict = field(default_factory=dict)
    portrait: tuple[np.ndarray, np.ndarray] | None = None
    exemplars: Exemplars | None = None
    portrait_cache: dict[str, np.ndarray] | None = None

    def __post_init__(self) -> None:
        n = self.shape_model.n_points
        if len(self.frame.points) != n:
            raise ValueError(f"frame has {len(self.frame.points)} points, shape model has {n}")
        expected = self.frame.n_pixels * self.appearance_model.channels
        if self.appearance_model.mean.size != expected:
            raise ValueError(
                f"appearance vectors have {self.appearance_model.mean.size} values, "
                f"the frame needs {expected}"
            )
        if self.exemplars is not None and self.exemplars.n_points != n:
            raise ValueError(f"exemplars have {self.exemplars.n_points} points, the model {n}")
        if self.portrait_cache:
            problem = portrait_cache_problem(self.portrait_cache, self.portrait)
            if problem:
                raise ValueError(problem)

    @property
    def n_points(self) -> int:
        return self.shape_model.n_points

    @property
    def channels(self) -> int:
        return self.appearance_model.channels

    # -- analysis ------------------------------------------------------------------------
    def sample(self, image: np.ndarray, points: np.ndarray) -> np.ndarray:
        """The shape-normalised appearance vector (N * C,) of ``image``, face at ``points``."""
        return warp_to_frame(prepare_image(image, self.channels), points, self.frame).ravel()

    def project(self, image: np.ndarray, points: np.ndarray) -> AAMParams:
        """Pose, shape and appearance parameters of a face whose landmarks are known."""
        transform, p = self.shape_model.fit(points)
        lam = self.appearance_model.project(self.sample(image, points))
        return AAMParams(transform, p, lam)

    def shape_in_image(self, params: AAMParams) -> np.ndarray:
        """The model shape ``T(s0 + S p)`` (n, 2) in image coordinates."""
        return apply_transform(params.pose, self.shape_model.instance(params.p))

    # -- synthesis -----------------------------------------------------------------------
    def appearance_image(self, lam: np.ndarray | None = None) -> np.ndarray:
        """The appearance ``A0 + A lam`` laid out on the frame, float32 (H, W, C)."""
        vec = self.appearance_model.instance(lam)
        return self.frame.to_image(vec, self.channels)

    def render(
        self,
        params: AAMParams,
        out: np.ndarray,
        coverage: np.ndarray | None = None,
        origin: tuple[int, int] = (0, 0),
    ) -> np.ndarray:
        """Draw the model face for ``params`` into ``out`` (H, W, C) in place; returns coverage."""
        return render_from_frame(
            self.appearance_image(params.lam),
            self.frame,
            self.shape_in_image(params),
            out,
            coverage,
            origin,
        )

    def instance(
        self, p: np.ndarray | None = None, lam: np.ndarray | None = None, margin: int = 4
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render the face of parameters ``p``, ``lam`` on a black canvas (the paper's Figure 1).

        The shape is drawn at the scale of the reference frame, with ``margin`` pixels around.

        Returns
        -------
        image : (H, W, C) uint8
        mask : (H, W) bool, the pixels drawn
        """
        p = np.zeros(self.shape_model.n_params) if p is None else np.asarray(p, dtype=np.float64)
        shape = self.shape_model.instance(p)
        lo = np.floor(shape.min(axis=0)) - margin
        hi = np.ceil(shape.max(axis=0)) + margin
        w, h = (hi - lo + 1).astype(int)
        out = np.zeros((h, w, self.channels), dtype=np.uint8)
        transform = np.array([[1.0, 0.0, -lo[0]], [0.0, 1.0, -lo[1]]])
        cov = self.render(AAMParams(transform, p, lam), out)
        return out, cov > 0


def prepare_image(image: np.ndarray, channels: int) -> np.ndarray:
    """Convert an RGB or grey image to the model's channel count (uint8 or float32 kept)."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[2] not in (1, 3, 4):
        raise ValueError(f"expected an (H, W), (H, W, 3) or (H, W, 4) image, got {image.shape}")
    if image.shape[2] == 4:
        image = image[:, :, :3]
    if channels == image.shape[2]:
        return image
    if channels == 1:
        return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)[:, :, None]
    return np.repeat(image, 3, axis=2)


def build_aam(
    images: Sequence[np.ndarray],
    shapes: Sequence[np.ndarray],
    *,
    frame: ReferenceFrame | None = None,
    triangles: np.ndarray | None = None,
    base: int | None = None,
    shape_variance: float = 0.98,
    appearance_variance: float = 0.98,
    n_shape: int | None = None,
    n_appearance: int | None = None,
    n_pixels: int = 25_000,
    grey: bool = False,
    scheme: str = "custom",
    info: dict | None = None,
    exemplars: bool = True,
    portrait_scores: Sequence[float] | None = None,
    portrait: int | None = None,
) -> AAM:
    """Build a person-specific AAM from images and their landmarks.

    Parameters
    ----------
    images : sequence of (H, W, 3) RGB uint8 (or grey) images
    shapes : sequence of (n, 2) landmark arrays, one per image, in that image's pixels
    frame : ReferenceFrame, optional
        Share this reference frame (e.g. another person's, or the package's canonical one) so that
        models can be mapped onto each other. By default a frame is made from the base shape.
    triangles : (t, 3) int, optional
        Mesh triangulation when a frame is made (default: Delaunay on the base shape).
    base : int, optional
        Use training sample ``base`` as the base shape and appearance instead of the means
        (Section 5 of the paper).
    shape_variance, appearance_variance : float
        Fraction of variance to keep (ignored where ``n_shape`` / ``n_appearance`` is given).
    n_pixels : int
        Approximate pixel count of a frame made here.
    grey : bool
        Grey-level appearance instead of RGB.
    scheme : str
        Landmark scheme name stored with the model.
    exemplars : bool
        Keep the training images' real textures at native resolution (:class:`Exemplars`), for
        rendering clones with real detail.
    portrait_scores : sequence of float, optional
        A quality score per image (e.g. sharpness): the portrait is then the best-scoring of
        the images whose shape is nearly as close to the base as the nearest one's (within
        half a standard deviation).
    portrait : int, optional
        Use training image ``portrait`` as the portrait (the scores are then not used).
    """
    k = len(images)
    shapes_arr = _check_training_set(images, shapes, base)
    frame, aligned = _aligned_shapes(shapes_arr, frame, triangles, base, n_pixels)
    shape_model = build_shape_model(
        aligned, None if base is None else aligned[base], shape_variance, n_shape
    )

    channels = 1 if grey else 3
    vectors = _appearance_vectors(images, shapes_arr, frame, channels)
    appearance_model = build_appearance_model(
        vectors, channels, None if base is None else vectors[base], appearance_variance,
        n_appearance,
    )
    if portrait is not None and not 0 <= portrait < k:
        raise TrainingDataError(f"portrait {portrait} out of range for {k} images")
    nearest = (int(portrait) if portrait is not None
               else _portrait_index(shape_model, aligned, base, portrait_scores))
    portrait = _portrait(images[nearest], shapes_arr[nearest])
    meta = {"n_images": k, "base": "mean" if base is None else int(base), "portrait": nearest}
    meta.update(info or {})
    ex = None
    if exemplars and channels == 3:
        ex = build_exemplars(images, shapes_arr, aligned)
    return AAM(frame, shape_model, appearance_model, scheme, meta, portrait, ex)


def _aligned_shapes(shapes: np.ndarray, frame: ReferenceFrame | None,
                    triangles: np.ndarray | None, base: int | None, n_pixels: int
                    ) -> tuple[ReferenceFrame, np.ndarray]:
    """The reference frame (``frame``, or one made from the base shape) and the training
    ``shapes`` (k, n, 2) aligned by Procrustes in its pixels (see :func:`build_aam`)."""
    aligned, mean = generalized_procrustes(shapes)
    base_shape = mean if base is None else aligned[base]
    if frame is None:
        frame = ReferenceFrame.from_shape(base_shape, triangles, n_pixels=n_pixels)
    elif len(frame.points) != shapes.shape[1]:
        raise TrainingDataError(
            f"the reference frame has {len(frame.points)} points, the landmarks have "
            f"{shapes.shape[1]}"
        )
    # Express the aligned shapes in reference-frame pixels.
    to_frame = fit_similarity(base_shape, frame.points)
    return frame, apply_transform(to_frame, aligned)


def _appearance_vectors(images: Sequence[np.ndarray], shapes: np.ndarray,
                        frame: ReferenceFrame, channels: int) -> np.ndarray:
    """The training images' faces (at ``shapes``) warped onto ``frame``, (k, N * channels)."""
    return np.stack(
        [
            warp_to_frame(prepare_image(im, channels), s, frame).ravel()
            for im, s in zip(images, shapes, strict=True)
        ]
    )


def _portrait(image: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's portrait: the training ``image`` as RGB uint8, and a copy of its
    ``points``."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    return np.ascontiguousarray(image[:, :, :3], dtype=np.uint8), points.copy()


def _check_training_set(images, shapes, base: int | None) -> np.ndarray:
    """The shapes as one (k, n, 2) array, after checking the set can make a model."""
    k = len(images)
    if k != len(shapes):
        raise TrainingDataError(f"{k} images but {len(shapes)} shapes")
    if k < MIN_IMAGES:
        raise TrainingDataError(f"a model needs at least {MIN_IMAGES} images, got {k}")
    if k < RECOMMENDED_MIN_IMAGES:
        warnings.warn(
            f"building a model from only {k} images (15-20 are recommended); "
            "it will capture little of the face's range of expression",
            stacklevel=3,
        )
    shapes_arr = np.stack([np.asarray(s, dtype=np.float64) for s in shapes])
    if shapes_arr.ndim != 3 or shapes_arr.shape[2] != 2:
        raise TrainingDataError(f"shapes must all be (n, 2), got {shapes_arr.shape}")
    if not np.all(np.isfinite(shapes_arr)):
        raise TrainingDataError("a training shape has non-finite coordinates")
    if base is not None and not 0 <= base < k:
        raise TrainingDataError(f"base sample {base} out of range for {k} images")
    return shapes_arr


def _portrait_index(shape_model: ShapeModel, aligned: np.ndarray, base: int | None,
                    portrait_scores) -> int:
    """The training image the scene composites into: nearest the base shape, or the best
    scoring of those nearly as near."""
    k = len(aligned)
    # The portrait: the training image whose shape is nearest the base (Mahalanobis distance).
    train_p = np.stack([shape_model.project(s) for s in aligned])
    sd = np.sqrt(np.maximum(shape_model.eigenvalues, 1e-12))
    dist = np.sqrt(((train_p / sd) ** 2).sum(axis=1))
    nearest = int(np.argmin(dist)) if base is None else int(base)
    if base is None and portrait_scores is not None:
        scores = np.asarray(portrait_scores, dtype=np.float64)
        if scores.shape != (k,):
            raise TrainingDataError(f"{len(scores)} portrait scores for {k} images")
        near = np.flatnonzero(dist <= dist.min() + 0.5)  # nearly as near as the nearest
        nearest = int(near[np.argmax(scores[near])])
    return nearest
