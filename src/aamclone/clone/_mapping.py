"""The parameter mapping between a source AAM and a target AAM (Section 3 of the paper).

Three methods, as in the paper's Figure 4:

``"substitute"``
    (A) The target's base shape and appearance put into the *source* model:
    ``s = s0_t + S_s p_s``, ``A = A0_t + A_s lam_s`` (expression copied, not mapped).
``"map"``
    (B) Eq. 3: ``s = s0_t + S_t (R p_s)`` with ``R = S_t S_s^T`` the inner products of the unit
    basis vectors; appearance likewise with ``A_t A_s^T``.
``"map-residual"``
    (C) Eq. 4: Eq. 3 plus ``w * Res p_s``, the part of each source vector that the target space
    cannot express, added back with weight ``w`` in [0, 1].

The expression the source's displacements are measured from (:meth:`Mapping.between`'s
``reference``, one of :data:`REFERENCES`):

``"mean"``
    The paper's: the source's mean shape, which assumes that the two models' mean expressions
    are alike (Section 5 names this limitation): a mouth that the target's data mostly shows
    closed is then over-closed, or under-opened.
``"target"``
    The source's own rendition of the *target's* mean shape (projected onto the source model,
    within ``±2 σ``), so that a source frame showing the target's mean expression maps onto
    the target's mean; but that rendition carries the target's face shape and head pose too (a
    target that mostly looks down, a wider jaw), and measuring from it moves them into the
    clone: the target's face is distorted (``lp_d6`` onto the head-turned ``franck``: 93% of
    frames recognised as him).
``"openings"``
    The same rendition of the target's mean, but of its openings only -- the vertical shape of
    the lips and of each eye about their own centres (68-point models; other schemes use
    ``"target"``), with its inner lips then parted exactly as the target mean's (in
    inter-ocular distances), the face outside the mouth kept: a shut source mouth maps onto a
    shut one, not onto crossed lips. Face shape, where the features sit, their widths and the
    pose in the shape are measured from the source's mean. Over 15 pairs of different people
    from the shared clips, this met the evaluation's mouth and identity goals on 11 pairs
    (``"target"``: 9), with the mean identity distance 0.412 (0.441). Between two models of
    *one* person, though, the means differ in expression and pose only, and ``"target"`` is
    right (self-reenactment of the 11 shared clips: median gap closed 0.53 with it, 0.45 with
    ``"openings"``).
``"auto"`` (default)
    ``"target"`` for one person, ``"openings"`` for two, judged by dlib's embeddings of the two
    portraits (see :func:`one_person`; blended when unsure). For one person it also takes off
    the target's base what the rendition cannot express of the target's mean (a mouth that the
    target's data shows open and the source's never does), so that with ``"map-residual"`` and
    no clamping a source frame maps onto its own shape, only moved into the target's frame
    (self-reenactment of the 11 shared clips: median gap closed 0.58 against 0.53 without it).

A one-shot source (a single neutral photo) always measures from its own mean.

Between two people the *appearance* is measured from the portraits likewise (with the weight
of two people, :attr:`Mapping.appearance_offset`): the source's change from its portrait,
mapped, is added to the target portrait's parameters, where Eq. 3 adds the change from the
source's mean to the target's mean. The real-texture renderer draws the portrait plus the
change from it, so about the means every clone of a video target carried the portrait's
offset from its model's average face, negated: a pale veil over the face, drawn towards the
average (franck, lp_d0, vr4, vr5 washed out). Measured from the portraits (lp_d6, cap13_edit2,
vr2, lp_d3 onto every other shared clip, 56 pairs): face sharpness at least 0.8 of the
target's real frames on 45 pairs (31 before), every goal of the cross-person evaluation met
on 6 (3); but mouth shape 49 -> 44 pairs in its goal and eye-opening amplitude 39 -> 33 (the
average face's half-open mouth and softer lids had read as wider openings). Not for a
one-photo target (its mean is its photo; the driver's offset from its own portrait lowered
lp_d3's brows and the sharpness there: pairs meeting every goal 28 -> 21 of 90).

Convention: shapes are ``(n, 2)`` float ``(x, y)`` in reference-frame pixels (the models' own
coordinates; a similarity pose takes them into an image); shape vectors interleave
``(x1, y1, ..., xn, yn)``. Appearance vectors are ``(N * C,)`` over the shared reference frame's
pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import IncompatibleModelsError
from ..landmarks import (
    IBUG68_INNER_LIP_PAIRS,
    eye_opening,
    face_axes,
    interocular_distance,
    is_ibug68,
    mouth_opening,
    mouth_width,
)
from ..model import AAM, AppearanceModel, apply_transform, fit_similarity
from ._aspect import MouthAspect
from ._brows import BrowTransfer
from ._identity import one_person
from ._lids import LidTransfer
from ._philtrum import PhiltrumHold
from ._regions import GAIN_REGIONS_68, OPENING_REGIONS_68, vertex_gains

__all__ = ["METHODS", "REFERENCES", "Mapping", "check_compatible"]

#: The mapping methods, in the order of the paper's Figure 4 (A, B, C).
METHODS = ("substitute", "map", "map-residual")

#: What source displacements can be measured from (see the module docstring).
REFERENCES = ("auto", "openings", "target", "mean")


def check_compatible(source: AAM, target: AAM) -> None:
    """Raise :class:`~aamclone.errors.IncompatibleModelsError` unless the models can be mapped.

    They must share the landmark scheme, the number of points, the reference frame (so that
    appearance vectors are in one pixel space) and the number of colour channels.
    """
    problems = []
    if source.scheme != target.scheme:
        problems.append(f"landmark scheme {source.scheme!r} vs {target.scheme!r}")
    if source.n_points != target.n_points:
        problems.append(f"number of points {source.n_points} vs {target.n_points}")
    elif not source.frame.same_as(target.frame):
        problems.append(
            f"reference frame {source.frame.key} ({source.frame.shape[1]}x"
            f"{source.frame.shape[0]} px, {source.frame.n_pixels} pixels) vs "
            f"{target.frame.key} ({target.frame.shape[1]}x{target.frame.shape[0]} px, "
            f"{target.frame.n_pixels} pixels); build the target with frame=source.frame"
        )
    if source.channels != target.channels:
        problems.append(f"colour channels {source.channels} vs {target.channels}")
    if problems:
        raise IncompatibleModelsError(
            "the source and target models cannot be mapped: different " + "; ".join(problems)
        )


@dataclass(frozen=True)
class _Limits:
    """Precomputed ``±k σ`` limits of one parameter vector (same rule as ``clamp_params``).

    Entries with infinite ``hi`` are never clamped (appearance-residual coordinates).
    """

    lo: np.ndarray
    hi: np.ndarray
    mean: np.ndarray
    std: np.ndarray  # std with zeros replaced by 1, as clamp_params does for the ellipsoid
    inv_std: np.ndarray
    k: float
    ellipsoid: bool
    n_clamped: int  # the first n_clamped entries take part in the ellipsoid

    @classmethod
    def of(cls, mean: np.ndarray, std: np.ndarray, k: float, ellipsoid: bool, extra: int = 0):
        mean = np.concatenate([np.asarray(mean, np.float64), np.zeros(extra)])
        std = np.concatenate([np.asarray(std, np.float64), np.full(extra, np.inf)])
        lo = mean - k * std
        hi = mean + k * std
        safe = np.where(std > 0, std, 1.0)
        return cls(lo, hi, mean, safe, 1.0 / safe, float(k), ellipsoid, len(mean) - extra)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Clamp ``x`` (a fresh array, possibly modified in place); return the clamped values."""
        if not self.ellipsoid:
            # Two ufuncs with out= are ~3x cheaper than np.clip on these tiny vectors.
            np.maximum(x, self.lo, out=x)
            return np.minimum(x, self.hi, out=x)
        m = self.n_clamped
        if m == len(x):
            z = (x - self.mean) * self.inv_std
            r2 = float(z @ z)
            if r2 > self.k * self.k:
                x = self.mean + z * (self.k / np.sqrt(r2)) * self.std
            return x
        z = (x[:m] - self.mean[:m]) * self.inv_std[:m]
        r2 = float(z @ z)
        if r2 > self.k * self.k:
            x[:m] = self.mean[:m] + z * (self.k / np.sqrt(r2)) * self.std[:m]
        return x


def _rotate_rows(rows: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Apply ``v -> v @ rot`` to every point of interleaved shape vectors ``rows`` (k, 2n)."""
    k = rows.shape[0]
    return (rows.reshape(k, -1, 2) @ rot).reshape(k, -1)


@dataclass(frozen=True, eq=False)
class Mapping:
    """A precomputed source -> target parameter mapping; see :meth:`between`.

    Attributes
    ----------
    source, target : AAM
        The models (compatible: same scheme, points, reference frame and channels).
    method : str
        One of :data:`METHODS`.
    shape_R : (q, r) float64
        Eq. 3's inner products ``<s_i^s, s_j^t>`` between the source's ``r`` and the target's
        ``q`` unit shape vectors, after rotating the target's into the source's orientation.
    appearance_R : (l_t, l_s) float64
        ``A_t A_s^T``, the same for appearance (shared frame, so no alignment is needed).
    scale : float
        Size of the source's base shape relative to the target's (the similarity taking
        ``s0_t`` onto ``s0_s``); mapped displacements are divided by it so that the displacement
        *relative to face size* is what transfers.
    rotation : (2, 2) float64
        The rotation part of that similarity.
    shape_residual : (r, 2n) float64
        Row ``i``: the component of source vector ``i`` that the target space cannot express, in
        target coordinates, per unit of ``p_s[i]`` (unweighted).
    appearance_model : AppearanceModel
        The model whose parameters :meth:`apply` returns: the target's own for ``"map"`` and
        ``"map-residual"``; the target's mean with the source's vectors for ``"substitute"``; the
        target's vectors extended with the orthonormalised appearance residuals when
        :attr:`appearance_weight` is positive. Render with ``appearance_model.instance(lam)``.
    residual_weight, appearance_residual, k, ellipsoid, gain, region_gains, appearance_gain,
    reference
        The options given to :meth:`between` (``appearance_residual`` None: chosen, see
        :attr:`appearance_weight`).
    appearance_weight : float
        The weight of the appearance residuals in force: ``appearance_residual``, or for None
        :attr:`one_person` with ``"map-residual"`` (0 otherwise). A target without appearance
        modes (one photo) does not use it: it takes the source's whole appearance change.
    reference_p : (r,) float64
        The source parameters that displacements are measured from (zeros for
        ``reference="mean"``; the source's rendition of the target's base for ``"target"``, or
        of its mouth and eye openings for ``"openings"``, or a blend of the two for ``"auto"``).
    one_person : float
        With ``reference="auto"``: how surely source and target are one person (0..1, from
        their portraits), the weight of the ``"target"`` reference in the blend (NaN for the
        other references, and for a one-shot source, which measures from its own mean).
    appearance_offset : (l,) float64 or None
        Added to the mapped appearance parameters before they are held to ``±k σ``: between
        two people (in proportion to their weight, see :attr:`one_person`) the target
        portrait's parameters less the mapped parameters of the source's portrait, so that
        the source's change from its portrait is added to the target's (see the module
        docstring). None for one person, ``"substitute"``, the ``"target"`` and ``"mean"``
        references, a one-photo target and models without portraits.
    mouth_size_gain : float
        The gain in force on the mouth's displacements beside ``gain`` and ``region_gains``:
        between two people the target's shut mouth's width over the source's
        (:func:`shut_mouth_width`, held to MOUTH_SIZE_GAIN), so that a round mouth stays
        round on a wider one; 1 for one person and for the ``"target"`` and ``"mean"``
        references.
    corner_offset : (n, 2) float64 or None
        Added to the target's base shape (target coordinates, the mouth's points only):
        between two people (in proportion to their weight) what puts the target's mouth
        corners where its portrait has them when the source's face is its portrait's, see
        CORNERS_AT_REST. None for one person, ``"substitute"``, the ``"target"`` and
        ``"mean"`` references, a one-photo target or source, models without portraits or 68
        points, and where the corners are already within CORNERS_AT_REST's least move.
    """

    source: AAM
    target: AAM
    method: str
    shape_R: np.ndarray
    appearance_R: np.ndarray
    scale: float
    rotation: np.ndarray
    shape_residual: np.ndarray
    appearance_model: AppearanceModel
    residual_weight: float
    appearance_residual: float | None
    k: float | None
    ellipsoid: bool
    gain: float
    region_gains: dict[str, float] | None
    appearance_gain: float
    reference: str
    reference_p: np.ndarray
    one_person: float
    appearance_weight: float
    mouth_size_gain: float
    appearance_offset: np.ndarray | None
    # Precomputed per-frame operators (see apply), set by between() (not constructor options).
    _p_op: np.ndarray | None = field(init=False, repr=False)
    _basis: np.ndarray = field(init=False, repr=False)
    _res: np.ndarray | None = field(init=False, repr=False)
    _mean: np.ndarray = field(init=False, repr=False)
    _a_op: np.ndarray | None = field(init=False, repr=False)
    _src_shape_limits: _Limits | None = field(init=False, repr=False)
    _tgt_shape_limits: _Limits | None = field(init=False, repr=False)
    _src_app_limits: _Limits | None = field(init=False, repr=False)
    _tgt_app_limits: _Limits | None = field(init=False, repr=False)
    _lids: LidTransfer | None = field(init=False, repr=False)
    _brows: BrowTransfer | None = field(init=False, repr=False)
    # With appearance_offset: what the source's portrait maps onto (the appearance gain's
    # centre).
    _a_centre: np.ndarray | None = field(init=False, repr=False)
    _philtrum: PhiltrumHold | None = field(init=False, repr=False)
    _aspect: MouthAspect | None = field(init=False, repr=False)
    corner_offset: np.ndarray | None = field(init=False, repr=False)

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def between(
        cls, source: AAM, target: AAM, method: str = "map-residual", *,
        residual_weight: float = 1.0, appearance_residual: float | None = None,
        k: float | None = 3.0, ellipsoid: bool = False, gain: float = 1.0,
        region_gains: dict[str, float] | None = None, appearance_gain: float = 1.0,
        reference: str = "auto",
    ) -> Mapping:
        """Precompute the mapping from ``source`` parameters to ``target`` shapes/parameters.

        Parameters
        ----------
        source, target : AAM
            Models built on one reference frame (``build_aam(..., frame=source.frame)``).
        method : {"substitute", "map", "map-residual"}
            See the module docstring (paper Figure 4 A, B, C).
        residual_weight : float in [0, 1]
            Weight ``w`` of the shape residuals in ``"map-residual"`` (0 gives Eq. 3, 1 gives
            Eq. 4); ignored by the other methods.
        appearance_residual : float in [0, 1], optional
            Weight of the appearance residuals: the source's appearance change that the
            target's vectors cannot express, added as extra, unclamped components of the
            returned ``appearance_model`` (the paper uses none: 0). None (default): the weight
            of one person (:attr:`one_person`, from the portraits) for ``"map-residual"`` with
            ``reference="auto"``, 0 otherwise. Between two models of one person the source's
            appearance change is that person's (the cheeks and folds of a smile the target's
            frames never show): self-reenactment of the 11 shared clips closed a median 0.68
            of the gap with it (0.64 without, every clip better; lp_d19 0.58 against 0.46).
            Between two people it carries the source's skin and light: with weight 1, lp_d6
            onto six others moved every clone further from its target (embedding distance
            +0.05 on average) and lowered the brows' correlation (lp_d0: 0.41 against 0.93).
        k : float or None
            Hold mapped parameters within ``±k σ`` of the *target's* training data (the paper:
            3); for ``"substitute"`` (and for the residual term of ``"map-residual"``) the
            source parameters are held within the *source's* ``±k σ``. None: no clamping.
            With ``reference="auto"`` the target's *shape* limits widen with the weight of one
            person, ``k / (1 - w)``, and go at ``w = 1``: a source's own expressions are the
            target's person's, however far beyond the target's data they go (self-reenactment
            of ``lp_d3``: mouth amplitude 0.60 held, 0.88 not). A one-photo target's shape
            limits are :data:`ONE_SHOT_SHAPE_WIDEN` times wider (its spread is the expression
            basis's, not its own).
        ellipsoid : bool
            Clamp the Mahalanobis distance to ``k`` instead of each parameter to its box.
        gain : float
            Expression gain on the whole shape displacement from the target's base shape
            (exaggerate > 1, attenuate < 1); applied after clamping.
        region_gains : dict, optional
            Extra per-region gains on the displacement, e.g. ``{"mouth": 1.5, "brows": 0.5}``,
            regions ``jaw``, ``brows``, ``nose``, ``eyes``, ``mouth`` (68-point models only).
        appearance_gain : float
            Gain on the mapped appearance parameters (after clamping).
        reference : {"auto", "openings", "target", "mean"}
            The expression the source's displacements are measured from (default ``"auto"``):
            see the module docstring.

        Raises
        ------
        IncompatibleModelsError
            The models differ in scheme, number of points, reference frame or channels.
        ValueError
            Unknown method, weights outside [0, 1], or region gains for a non-68-point model.
        """
        check_compatible(source, target)
        _check_options(method, residual_weight, appearance_residual, k, reference)
        region_gains = dict(region_gains) if region_gains else None
        g = np.repeat(vertex_gains(target.n_points, gain, region_gains), 2)  # (2n,) x and y
        rel = _ShapeRelation.of(source, target, reference)
        g, mouth_gain = _with_mouth_size_gain(g, source, target, rel, reference)
        ops, appearance_R, app_weight = _operators(
            source, target, rel, g, method, residual_weight, appearance_residual, k, ellipsoid)
        app_offset, app_centre = _appearance_offset(source, target, rel, reference, ops)
        mapping = cls(
            source=source, target=target, method=method, appearance_model=ops.appearance_model,
            appearance_R=appearance_R, appearance_weight=app_weight, one_person=rel.one_person,
            shape_R=rel.shape_R, scale=rel.scale, rotation=rel.rotation, reference=reference,
            shape_residual=rel.shape_residual, reference_p=rel.reference_p, gain=float(gain),
            residual_weight=float(residual_weight), appearance_gain=float(appearance_gain),
            appearance_residual=None if appearance_residual is None else float(appearance_residual),
            k=None if k is None else float(k), ellipsoid=bool(ellipsoid), region_gains=region_gains,
            mouth_size_gain=mouth_gain, appearance_offset=app_offset)
        mapping._set_operators(ops, rel, g,
                               *_driver_transfers(source, target, rel, reference, g[::2]),
                               app_centre, _philtrum_hold(source, target, rel, reference),
                               _mouth_aspect(source, rel, reference))
        # (Measured on the mapping itself: the driver's corners map through the modes at
        # their own gain.)
        rest = None if method == "substitute" else _corners_at_rest(
            mapping, _two_people_weight(rel, reference))
        object.__setattr__(mapping, "corner_offset", rest)
        if rest is not None:
            object.__setattr__(mapping, "_mean", mapping._mean + rest.ravel())
        return mapping

    def _set_operators(self, ops: _Operators, rel: _ShapeRelation, gains: np.ndarray,
                       lids: LidTransfer | None, brows: BrowTransfer | None,
                       app_centre: np.ndarray | None, philtrum: PhiltrumHold | None,
                       aspect: MouthAspect | None) -> None:
        """Set the per-frame operators (see :meth:`apply`) of a mapping :meth:`between` is
        making: ``ops``, the target's base moved by ``rel`` (``gains`` (2n,) the gains on the
        displacement), the eyelids' and the brows' transfers ``lids`` and ``brows``, what the
        source's portrait maps onto ``app_centre`` (with an appearance offset), the upper
        lip's hold below the nose ``philtrum``, the open mouth's shape ``aspect``."""
        st = self.target.shape_model
        operators = {
            "_p_op": None if ops.p_op is None else np.ascontiguousarray(ops.p_op),
            "_basis": np.ascontiguousarray(ops.basis),
            "_res": None if ops.res is None else np.ascontiguousarray(ops.res),
            "_mean": np.ascontiguousarray(st.mean.ravel() + rel.base_offset
                                          - rel.mouth_widen * gains, dtype=np.float64),
            "_a_op": None if ops.a_op is None else np.ascontiguousarray(ops.a_op),
            "_src_shape_limits": ops.src_shape,
            "_tgt_shape_limits": ops.tgt_shape,
            "_src_app_limits": ops.src_app,
            "_tgt_app_limits": ops.tgt_app,
            "_lids": lids,
            "_brows": brows,
            "_a_centre": app_centre,
            "_philtrum": philtrum,
            "_aspect": aspect,
        }
        for name, value in operators.items():
            object.__setattr__(self, name, value)  # frozen: set once, here

    #: The options of :meth:`between` that :meth:`replace` changes, by name (the attributes
    #: of the same names hold them).
    OPTIONS = ("method", "residual_weight", "appearance_residual", "k", "ellipsoid", "gain",
               "region_gains", "appearance_gain", "reference")

    @property
    def options(self) -> dict:
        """This mapping's :data:`OPTIONS` and their values."""
        return {name: getattr(self, name) for name in self.OPTIONS}

    def _options(self, **changes) -> dict:
        """This mapping's options with ``changes`` (TypeError for an unknown one)."""
        current = self.options
        unknown = set(changes) - set(current)
        if unknown:
            raise TypeError(f"unknown mapping options: {', '.join(sorted(unknown))}")
        current.update(changes)
        return current

    def check_options(self, **changes) -> None:
        """Raise as :meth:`replace` would for ``changes``, without building the mapping."""
        o = self._options(**changes)
        _check_options(o["method"], o["residual_weight"], o["appearance_residual"], o["k"],
                       o["reference"])
        vertex_gains(self.target.n_points, o["gain"], o["region_gains"])

    def replace(self, **options) -> Mapping:
        """A mapping between the same models with some options changed (e.g. ``gain=1.5``)."""
        return Mapping.between(self.source, self.target, **self._options(**options))

    def __repr__(self) -> str:
        s, t = self.source, self.target
        opts = f"k={self.k}, ellipsoid={self.ellipsoid}, gain={self.gain:g}"
        if self.method == "map-residual":
            opts += f", residual_weight={self.residual_weight:g}"
        if self.region_gains:
            opts += f", region_gains={self.region_gains}"
        if self.appearance_gain != 1.0:
            opts += f", appearance_gain={self.appearance_gain:g}"
        if self.appearance_weight:
            opts += f", appearance residuals {self.appearance_weight:.2g}"
        return (f"Mapping({self.method!r}, source {s.shape_model.n_params}/"
                f"{s.appearance_model.n_params} -> target {t.shape_model.n_params}/"
                f"{t.appearance_model.n_params} shape/appearance parameters, {opts})")

    # -- per frame ---------------------------------------------------------------------------
    def apply_shape(self, p_s: np.ndarray) -> np.ndarray:
        """The target shape ``(n, 2)`` in target reference-frame coordinates for source ``p_s``
        (between two people with its upper lip held below the nose, see :mod:`._philtrum`, and
        its open mouth in the driver's opening over width, see :mod:`._aspect`)."""
        p = np.array(p_s, dtype=np.float64)  # a copy: the limits clamp in place
        if self._src_shape_limits is not None:
            p = self._src_shape_limits(p)
        p -= self.reference_p
        if self._p_op is None:  # substitute: the source's own parameters on rotated vectors
            d = p @ self._basis
        else:
            q = self._p_op @ p
            if self._tgt_shape_limits is not None:
                q = self._tgt_shape_limits(q)
            d = q @ self._basis
            if self._res is not None:
                d += p @ self._res
        d += self._mean
        shape = d.reshape(-1, 2)
        if self._philtrum is not None:
            shape = self._philtrum.apply(shape, p)
        return shape if self._aspect is None else self._aspect.apply(shape, p)

    def apply_landmarks(self, shape: np.ndarray, source_points: np.ndarray | None
                        ) -> np.ndarray:
        """``shape`` (a mapped target shape, ``(n, 2)``) with its eyelids and brows taken
        from the driver's landmarks ``source_points`` (``(n, 2)`` image pixels; see
        :class:`~aamclone.clone.LidTransfer` and :class:`~aamclone.clone.BrowTransfer`):
        between two people (with the ``"auto"`` or ``"openings"`` reference, 68-point models)
        the lids and brows follow the driver's, the lids held to what the target's eyes can
        do. ``shape`` itself where that does not apply."""
        if self._lids is not None:
            shape = self._lids.apply(shape, source_points)
        if self._brows is not None:
            shape = self._brows.apply(shape, source_points)
        return shape

    def apply_appearance(self, lam_s: np.ndarray) -> np.ndarray:
        """Parameters of :attr:`appearance_model` for source appearance parameters ``lam_s``."""
        if self._a_op is None:  # substitute
            lam = np.array(lam_s, dtype=np.float64)
            if self._src_app_limits is not None:
                lam = self._src_app_limits(lam)
        else:
            lam = self._a_op @ np.asarray(lam_s, dtype=np.float64)
            offset = self.appearance_offset
            if offset is not None:
                lam += offset
            if self._tgt_app_limits is not None:
                lam = self._tgt_app_limits(lam)
            if self.appearance_gain != 1.0 and offset is not None:
                # The gain scales the change from the target's portrait, not from its mean.
                return self._a_centre + self.appearance_gain * (lam - self._a_centre)
        if self.appearance_gain != 1.0:
            lam *= self.appearance_gain
        return lam

    def apply(self, p_s: np.ndarray, lam_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map one frame's source parameters.

        Parameters
        ----------
        p_s : (r,) source shape parameters
        lam_s : (l_s,) source appearance parameters

        Returns
        -------
        shape : (n, 2) float64
            The target shape in target reference-frame coordinates (pose it with a similarity,
            e.g. the target scene's own, to get image coordinates).
        lam : (l,) float64
            Parameters of :attr:`appearance_model` (the target's appearance model unless the
            method is ``"substitute"`` or appearance residuals are on).
        """
        return self.apply_shape(p_s), self.apply_appearance(lam_s)


#: A one-photo target has no training data of its own: its shape parameters' spread is the
#: expression basis's (smiles and talking of other people), and its shape limits are that
#: many times wider. Held to 3 sigma of the basis, expressive drivers' wide-open mouths were
#: cut: lp_d18, lp_d6 and lp_d3 onto eight London photos, mouth-opening amplitude (dlib on the
#: clones over dlib on the driver) median 0.76, mouth shape 0.69, lp_d18's mouth-width amplitude
#: 0.55-0.77; at 5 sigma (this widening) 0.80, 0.73 and 0.81-1.06; unheld, 0.77 and 0.69.
#: Onto 30 photos (90 pairs, with the mouth's colour from lips to lips): pairs meeting the
#: mouth-amplitude goal 34 -> 49, mouth shape 20 -> 27, every goal 6 -> 12.
ONE_SHOT_SHAPE_WIDEN = 5.0 / 3.0

#: Appearance residuals (of unit source vectors) at or under this length are dropped.
RESIDUAL_FLOOR = 1e-3


def _extend_appearance(
    a_t: AppearanceModel, a_s: AppearanceModel, appearance_R: np.ndarray
) -> tuple[AppearanceModel, np.ndarray]:
    """The target appearance model extended by an orthonormal basis of the appearance residuals.

    Returns the extended model and ``coords`` (k, l_s): the residual of source vector ``i`` is
    ``E^T coords[:, i]`` with ``E`` the new rows.
    """
    comps_t = a_t.components.astype(np.float64)
    res = a_s.components.astype(np.float64) - appearance_R.T @ comps_t  # (l_s, N*C)
    u, sv, vt = np.linalg.svd(res, full_matrices=False)  # res = u diag(sv) vt
    # The source's vectors have unit length: a residual a thousandth of one is float32 noise
    # (between a model and itself, or one spanning the other).
    keep = sv > RESIDUAL_FLOOR
    e = vt[keep]  # (k, N*C) orthonormal, orthogonal to the target's vectors
    coords = (u[:, keep] * sv[keep]).T  # (k, l_s)
    # Variance along the new directions, from the source's parameter variance.
    var = (coords**2) @ a_s.eigenvalues
    model = AppearanceModel(
        mean=a_t.mean,
        components=np.vstack([a_t.components, e.astype(np.float32)]),
        eigenvalues=np.concatenate([a_t.eigenvalues, var]),
        param_mean=np.concatenate([a_t.param_mean, np.zeros(len(var))]),
        param_std=np.concatenate([a_t.param_std, np.sqrt(var)]),
        channels=a_t.channels,
    )
    return model, coords


def _check_options(method: str, residual_weight: float, appearance_residual: float | None,
                   k: float | None, reference: str) -> None:
    if method not in METHODS:
        raise ValueError(f"unknown mapping method {method!r} (one of {', '.join(METHODS)})")
    for name, v in (("residual_weight", residual_weight),
                    ("appearance_residual", appearance_residual)):
        if v is not None and not 0.0 <= v <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {v}")
    if k is not None and k <= 0:
        raise ValueError(f"k must be positive (or None for no clamping), got {k}")
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {', '.join(map(repr, REFERENCES))}, "
                         f"got {reference!r}")


@dataclass(frozen=True)
class _ShapeRelation:
    """How the two shape models relate: Eq. 3's R, Eq. 4's residuals, the alignment."""

    scale: float
    rotation: np.ndarray
    source_vectors: np.ndarray  # (r, 2n)
    target_vectors: np.ndarray  # (q, 2n)
    reference_p: np.ndarray
    shape_R: np.ndarray
    shape_residual: np.ndarray
    base_offset: np.ndarray  # (2n,) added to the target's mean (target coordinates)
    one_person: float  # "auto": the weight of the whole rendition (NaN otherwise)
    # (2n,) What the reference's mouth lacks of the source's own width at its opening
    # (:func:`_mouth_widened`, in target coordinates): taken off the target's base, mapped.
    mouth_widen: np.ndarray

    @classmethod
    def of(cls, source: AAM, target: AAM, reference: str) -> _ShapeRelation:
        ss, st = source.shape_model, target.shape_model
        # Similarity taking the target's base shape onto the source's: compare like with like
        # by turning the target's vectors into the source's orientation (unit length is kept).
        sim = fit_similarity(st.mean, ss.mean)
        scale = float(np.hypot(sim[0, 0], sim[1, 0]))
        rot = sim[:, :2] / scale
        s_s = ss.components.astype(np.float64)  # (r, 2n)
        s_t = st.components.astype(np.float64)  # (q, 2n)
        p_ref = np.zeros(ss.n_params)
        offset = np.zeros(2 * ss.n_points)
        widen = np.zeros(2 * ss.n_points)
        same = float("nan")
        # A one-shot source's mean is its own neutral photo: displacements from it are already
        # the expression (projecting another face onto its borrowed modes would add identity).
        if reference != "mean" and not source.info.get("one_shot"):
            aligned = apply_transform(sim, st.mean)
            p_ref = s_s @ (aligned - ss.mean).ravel()
            if reference == "auto":  # judged from the portraits only where it is used
                same = one_person(source, target)
            w = {"target": 1.0, "openings": 0.0}.get(reference, same)
            if w < 1 and is_ibug68(source.n_points):
                # The rendition's openings only, back in the source's parameters; its lips
                # then parted exactly as the target's mean's (the projection onto the source's
                # few modes misses: lp_d19's rendition of lp_d3's 0.09 IOD was 0.13, and every
                # mapped mouth was 0.04 IOD more shut, its lips crossed when his were shut).
                openings = s_s @ _openings((p_ref @ s_s).reshape(-1, 2)).ravel()
                openings = _with_mouth_gap(ss, openings, aligned)
                p_ref = w * p_ref + (1.0 - w) * openings
            lim = 2.0 * ss.param_std
            p_ref = np.clip(p_ref, ss.param_mean - lim, ss.param_mean + lim)
            if w < 1 and is_ibug68(source.n_points):
                widen = (1.0 - w) * _reference_widened(source, ss.instance(p_ref), aligned)
            if reference == "auto" and same > 0:
                # One person: what the rendition cannot express of the target's mean (a mouth
                # that one model's data shows open and the other's never) is expression too;
                # taken off the target's base, a source frame maps onto its own shape.
                missing = aligned - ss.mean - (p_ref @ s_s).reshape(-1, 2)
                offset = -same * _rotate_rows(missing.reshape(1, -1), rot)[0] / scale
        s_t_rot = _rotate_rows(s_t, rot.T)
        shape_R = s_t_rot @ s_s.T  # (q, r), Eq. 3
        # Residual (Eq. 4): what each unit source vector loses in the target space,
        #   res_i = s_i^s - S_t^T R[:, i].
        # The paper writes delta_i = delta_t - delta_s, the *negative* of this; adding that
        # back would remove the missing component twice over. We add back the part missing.
        res_src = s_s - shape_R.T @ s_t_rot  # (r, 2n), source orientation
        shape_residual = _rotate_rows(res_src, rot) / scale  # into target coordinates
        return cls(scale, rot, s_s, s_t, p_ref, shape_R, shape_residual, offset, same,
                   _rotate_rows(widen.reshape(1, -1), rot)[0] / scale)


def _two_people_weight(rel: _ShapeRelation, reference: str) -> float:
    """How far what is done only between two people applies (the lids' and brows' own
    transfers, the mouth's size): 1 with ``"openings"``, the complement of
    :attr:`Mapping.one_person` with ``"auto"`` (1 where that is NaN: a one-shot source), 0 with
    ``"target"`` and ``"mean"``."""
    if reference not in ("auto", "openings"):
        return 0.0
    if reference == "openings" or not np.isfinite(rel.one_person):
        return 1.0
    return 1.0 - rel.one_person


def _driver_transfers(source: AAM, target: AAM, rel: _ShapeRelation, reference: str,
                      gains: np.ndarray) -> tuple[LidTransfer | None, BrowTransfer | None]:
    """The eyelids' and the brows' own transfers (two people, 68 points), or Nones."""
    weight = _two_people_weight(rel, reference)
    if not is_ibug68(source.n_points) or weight <= 0:
        return None, None
    base = target.shape_model.mean + rel.base_offset.reshape(-1, 2)
    shapes = None if target.exemplars is None else target.exemplars.shapes
    source_shapes = None if source.exemplars is None else source.exemplars.shapes
    lids = LidTransfer.of(source.shape_model.mean, _lids_at_rest(target, base),
                          shapes, bool(target.info.get("one_shot")), gains, weight,
                          source_shapes)
    brows = BrowTransfer.of(source.shape_model.mean, base, gains, weight, source_shapes)
    return lids, brows


def _lids_at_rest(target: AAM, base: np.ndarray) -> np.ndarray:
    """The face (68, 2) whose lids a video target's rest at, between two people: its mapped
    ``base`` (its mean's) or its portrait (the most neutral of its frames), whichever has its
    eyes the more open; ``base`` for a one-photo target (its mean is its photo).

    A model's mean is that of frames chosen to cover the person's expressions: franck's clip
    looks down at his notes, and his mean's eyes are 0.23 eye widths open where his portrait's
    are 0.35 (his widest 0.36), so lp_d6's wide-open eyes drove his to 0.26 on average: lids
    that look shut on every frame of her sheet. A portrait is one frame, and can be a squint
    (lp_d3's: 0.20, her mean 0.28); a neutral face's eyes are open.
    """
    if target.info.get("one_shot") or target.portrait is None:
        return base
    portrait = np.asarray(target.portrait[1], dtype=np.float64)
    return portrait if eye_opening(portrait) > eye_opening(base) else base


def _philtrum_hold(source: AAM, target: AAM, rel: _ShapeRelation,
                   reference: str) -> PhiltrumHold | None:
    """The upper lip's hold below the nose (two people, 68 points; see :mod:`._philtrum`),
    or None."""
    weight = _two_people_weight(rel, reference)
    if not is_ibug68(source.n_points) or weight <= 0:
        return None
    ss = source.shape_model
    base = target.shape_model.mean + rel.base_offset.reshape(-1, 2)
    return PhiltrumHold.of(ss.mean, ss.components, rel.reference_p, base, weight)


def _mouth_aspect(source: AAM, rel: _ShapeRelation, reference: str) -> MouthAspect | None:
    """The open mouth's opening over width from the driver's (two people, 68 points; see
    :mod:`._aspect`), or None."""
    weight = _two_people_weight(rel, reference)
    if not is_ibug68(source.n_points) or weight <= 0:
        return None
    ss = source.shape_model
    return MouthAspect.of(ss.mean, ss.components, rel.reference_p, weight)


def _appearance_offset(source: AAM, target: AAM, rel: _ShapeRelation, reference: str,
                       ops: _Operators) -> tuple[np.ndarray | None, np.ndarray | None]:
    """:attr:`Mapping.appearance_offset` (between two people, the target portrait's
    appearance parameters less the mapped ones of the source's portrait), and what the
    source's portrait maps onto with it; or None, None."""
    weight = _two_people_weight(rel, reference)
    if (weight <= 0 or ops.a_op is None or target.info.get("one_shot")
            or target.appearance_model.n_params == 0
            or source.portrait is None or target.portrait is None):
        return None, None
    mapped = ops.a_op @ source.project(*source.portrait).lam
    lam_t = np.zeros(ops.a_op.shape[0])  # the extra residual components, if any, stay 0
    lam_t[:target.appearance_model.n_params] = target.project(*target.portrait).lam
    offset = weight * (lam_t - mapped)
    centre = mapped + offset
    offset.setflags(write=False)
    centre.setflags(write=False)
    return offset, centre


#: Between two people the mouth's displacements are scaled by the target's mouth width over
#: the source's (each its shut mouth's, in inter-ocular distances), held to this range: a
#: round "oh" stays as round on a wider mouth. Unscaled, a clone's mouth opened as far as the
#: driver's in inter-ocular distances on a mouth up to 1.3 times as wide, and read as a wide
#: gape: lp_d6 (shut mouth 0.72 IOD wide) onto six London photos (0.77-0.83), the mapped
#: shape's opening over width at her 20 widest-open frames, over hers, 0.79-0.91; scaled,
#: 0.85-0.98 (on the rendered clones, by dlib, median 0.66 -> 0.70).
MOUTH_SIZE_GAIN = (0.8, 1.25)
#: The mouth's x and y entries in a 68-point shape vector.
_MOUTH_XY = np.stack([2 * GAIN_REGIONS_68["mouth"], 2 * GAIN_REGIONS_68["mouth"] + 1], 1).ravel()
#: A model's shut mouth: its exemplars (or mean) open at most this much (IODs).
_SHUT_MOUTH = 0.05


def shut_mouth_width(model: AAM) -> float:
    """The width of ``model``'s shut mouth (outer corners, points 48 and 54) over its
    inter-ocular distance: the median over its exemplars whose lips part at most
    _SHUT_MOUTH, else its mean shape's."""
    mean = model.shape_model.mean
    shapes = [mean] if model.exemplars is None else [*model.exemplars.shapes, mean]
    shut = [q for q in shapes if mouth_opening(q) <= _SHUT_MOUTH] or [mean]
    return float(np.median([mouth_width(q) for q in shut]))


def _with_mouth_size_gain(g: np.ndarray, source: AAM, target: AAM, rel: _ShapeRelation,
                          reference: str) -> tuple[np.ndarray, float]:
    """The per-coordinate gains ``g`` (2n,) with :func:`_mouth_size_gain`'s on the mouth, and
    that gain."""
    gain = _mouth_size_gain(source, target, rel, reference)
    if gain != 1.0:
        g = g.copy()
        g[_MOUTH_XY] *= gain
    return g, gain


def _mouth_size_gain(source: AAM, target: AAM, rel: _ShapeRelation, reference: str) -> float:
    """The gain on the mouth's displacements: MOUTH_SIZE_GAIN's for two people (in proportion
    to :attr:`Mapping.one_person`'s complement with ``"auto"``), 1 for one person."""
    weight = _two_people_weight(rel, reference)
    if not is_ibug68(target.n_points) or weight <= 0:
        return 1.0
    ratio = shut_mouth_width(target) / shut_mouth_width(source)
    # The displacements are mapped at the faces' size (the similarity between the means), and
    # the widths are in inter-ocular distances: a driver whose eyes sit closer than the
    # target's for her face's size (lp_d6 onto London 135_03: 0.89 of the target's IODs a
    # face-size pixel) gave mouths opened that much less for their width.
    ratio *= rel.scale * interocular_distance(target.shape_model.mean) \
        / interocular_distance(source.shape_model.mean)
    ratio = min(max(ratio, MOUTH_SIZE_GAIN[0]), MOUTH_SIZE_GAIN[1])
    return float(1.0 + weight * (ratio - 1.0))


#: The inner-lip gaps (inter-ocular distances) over which a model's frames count as opened
#: as far as a given gap (:func:`_mouth_widths_at`: a Gaussian's sigma).
WIDTH_AT_OPENING = 0.04
#: The reference's mouth is made as wide as the driver's own at its opening where the target's
#: mean mouth is shut (its gap, IODs, at most the first of these; not at all from the second):
#: a photo's, or a quiet video's. A talking target's mean opens as no one frame does, and the
#: driver's frames opened as far were other expressions: lp_d3's near lp_d10's 0.18 IOD
#: were grins, and her clones onto lp_d10 were drawn with pursed mouths (shape ratio 1.19 ->
#: 1.45).
SHUT_REFERENCE = (0.05, 0.1)
#: Between two people the target's base mouth (its mean's) has its corners moved up or down
#: so that the driver's portrait (the most neutral of its frames) maps to within the first of
#: these (IODs; one frame's reading of the corners) of the corners of the target's portrait,
#: by at most the second. A model's mean is that of its training
#: frames, chosen to cover the person's expressions: lp_d19's smiles put his mean's corners
#: 0.109 IOD above the middle of his lips, his portrait's 0.059 (the median of his clip's
#: frames 0.054), and every clone of lp_d3's pout onto him smiled; the driver's reference
#: (:class:`_ShapeRelation`) carries the target mean's openings, not its corners (lp_d3's
#: rendition of lp_d19's: 0.014 below, her own mean's 0.020). 56 video pairs (lp_d6,
#: cap13_edit2, vr2, lp_d3 onto the other shared clips), with no least move: mouth shape 47 ->
#: 45 pairs in the goal, mouth amplitude 52 -> 50 (dlib read cap13_edit2's openings on lp_d18
#: 0.87 -> 0.79 of his with corners moved 0.013); with 0.02: 48 and 51, brows 47 -> 49, every
#: goal 6 -> 5 (lp_d3 onto lp_d9: one frame of 50 whose upper lip dlib put under the nose).
CORNERS_AT_REST = (0.02, 0.08)


def corner_drop(points: np.ndarray) -> float:
    """How far a face's (68, 2) mouth corners (48, 54) sit below the middle of its lips (the
    inner lips' 62 and 66), across the line between its eyes, in inter-ocular distances
    (negative: above it, a smile)."""
    p = np.asarray(points, dtype=np.float64)
    down = face_axes(p)[1]
    return float((0.5 * (p[48] + p[54]) - 0.5 * (p[62] + p[66])) @ down) / max(
        interocular_distance(p), 1e-9)


def _corners_at_rest(mapping: Mapping, weight: float) -> np.ndarray | None:
    """The offset (n, 2) of ``mapping``'s target base mouth (target coordinates) that puts
    the target's mouth corners where its portrait has them when the driver's face is its
    portrait's (CORNERS_AT_REST), times ``weight`` (two people's); None for one person,
    without both portraits, or onto one photo (its mean is its photo)."""
    source, target = mapping.source, mapping.target
    if (weight <= 0.0 or target.info.get("one_shot") or source.info.get("one_shot")
            or source.portrait is None or target.portrait is None
            or not is_ibug68(target.n_points)):
        return None
    _, p_rest = source.shape_model.fit(np.asarray(source.portrait[1], dtype=np.float64))
    want = corner_drop(target.portrait[1]) - corner_drop(mapping.apply_shape(p_rest))
    least, most = CORNERS_AT_REST
    want = weight * float(np.sign(want) * np.clip(abs(want) - least, 0.0, most))
    if want == 0.0:
        return None
    mean = np.asarray(target.shape_model.mean, dtype=np.float64)
    iod = max(interocular_distance(mean), 1e-9)
    along, down = face_axes(mean)
    mouth = GAIN_REGIONS_68["mouth"]
    centre = 0.5 * (mean[48] + mean[54])
    half = 0.5 * float(np.hypot(*(mean[54] - mean[48])))
    # Down (or up) as the square of the distance from the mouth's middle along it: the
    # corners in full, the middle not at all, as a smile lifts them.
    t = np.clip(((mean[mouth] - centre) @ along) / half, -1.0, 1.0)
    out = np.zeros_like(mean, dtype=np.float64)
    out[mouth] = np.outer(want * iod * t * t, down)
    return out


def _reference_widened(source: AAM, reference: np.ndarray, aligned: np.ndarray) -> np.ndarray:
    """What the driver's ``reference`` (68, 2) lacks of its own mouth width at the opening of
    the target's ``aligned`` mean (:func:`_mouth_widened`, (2n,) source coordinates), in
    proportion to how shut that mean's mouth is (SHUT_REFERENCE)."""
    gap = mouth_opening(aligned)
    lo, hi = SHUT_REFERENCE
    shut = min(max((hi - gap) / (hi - lo), 0.0), 1.0)
    if shut <= 0.0:
        return np.zeros(2 * len(reference))
    return shut * _mouth_widened(reference, _mouth_widths_at(source, gap))


def _mouth_widths_at(model: AAM, opening: float) -> np.ndarray:
    """How wide ``model``'s person holds the mouth when its lips part ``opening`` (IODs):
    the outer corners' (48, 54) and inner corners' (60, 64) distances over the IOD ``(2,)``,
    the medians of its exemplars weighted by how near their opening is (WIDTH_AT_OPENING),
    its mean shape's without exemplars."""
    shapes = [model.shape_model.mean]
    if model.exemplars is not None and len(model.exemplars.shapes):
        shapes = list(model.exemplars.shapes)
    widths = np.array([_corner_widths(q) for q in shapes])  # (m, 2)
    z2 = ((np.array([mouth_opening(q) for q in shapes]) - opening) / WIDTH_AT_OPENING) ** 2
    near = np.exp(-0.5 * (z2 - z2.min()))  # the nearest weighs 1, however far
    out = np.empty(2)
    for j in range(2):
        order = np.argsort(widths[:, j])
        cum = np.cumsum(near[order])
        out[j] = widths[order[np.searchsorted(cum, 0.5 * cum[-1])], j]
    return out


def _corner_widths(points: np.ndarray) -> np.ndarray:
    """The outer (48-54) and inner (60-64) mouth corners' distances over the IOD ``(2,)``."""
    p = np.asarray(points, dtype=np.float64)
    iod = interocular_distance(p)
    return np.array([np.hypot(*(p[54] - p[48])), np.hypot(*(p[64] - p[60]))]) / iod


def _mouth_widened(shape: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """The displacement ``(2n,)`` that makes ``shape``'s (68, 2) mouth ``widths`` wide (outer
    and inner corners, IODs; :func:`_corner_widths`): its outer and its inner lips each
    stretched along their corners' line about their centre, nothing else moved."""
    out = np.zeros_like(shape, dtype=np.float64)
    have = _corner_widths(shape)
    iod = interocular_distance(shape)
    for idx, (a, b), want, now in ((np.arange(48, 60), (48, 54), widths[0], have[0]),
                                   (np.arange(60, 68), (60, 64), widths[1], have[1])):
        if not (now > 0 and np.isfinite(want)):
            continue
        axis = (shape[b] - shape[a]) / (now * iod)
        centre = 0.5 * (shape[a] + shape[b])
        along = (shape[idx] - centre) @ axis
        out[idx] = np.outer(along * (want / now - 1.0), axis)
    return out.ravel()


def _with_mouth_gap(ss, p: np.ndarray, aligned: np.ndarray) -> np.ndarray:
    """Source parameters ``p`` changed for their rendition's inner lips to part as the
    target's ``aligned`` mean's do (in inter-ocular distances), moving the face outside the
    mouth (jaw, brows, eyes, nose) as little as the source's modes allow.

    ``ss`` the source's shape model; ``aligned`` (68, 2) the target's mean in the source's
    reference frame. Points are ``(x, y)`` with y down: a lower lip's y is the larger."""
    n = ss.n_points
    gaps = np.zeros((len(IBUG68_INNER_LIP_PAIRS), 2 * n))
    for k, (upper, lower) in enumerate(IBUG68_INNER_LIP_PAIRS):
        gaps[k, 2 * lower + 1], gaps[k, 2 * upper + 1] = 1.0, -1.0
    s_s = ss.components.astype(np.float64)
    scale = interocular_distance(ss.mean) / interocular_distance(aligned)
    want = (gaps @ aligned.ravel()) * scale
    miss = want - gaps @ ss.instance(p).ravel()
    rest = np.setdiff1d(np.arange(n), GAIN_REGIONS_68["mouth"])
    rest_xy = np.stack([2 * rest, 2 * rest + 1], axis=1).ravel()
    # Least squares in units of the source's standard deviations: the gaps weigh 100 times a
    # point outside the mouth (in pixels), and a small ridge keeps parameters sane where the
    # modes cannot part the lips alone.
    sd = np.asarray(ss.param_std, dtype=np.float64)
    a_gap = (gaps @ s_s.T) * sd
    a_rest = s_s[:, rest_xy].T * sd
    lhs = 100.0 * a_gap.T @ a_gap + a_rest.T @ a_rest + 1e-2 * np.eye(len(sd))
    return p + np.linalg.solve(lhs, 100.0 * a_gap.T @ miss) * sd


def _openings(displacement: np.ndarray) -> np.ndarray:
    """The part of a (68, 2) displacement that opens or closes the mouth and the eyes: the
    vertical displacement of each opening's points about their mean (zero elsewhere)."""
    out = np.zeros_like(displacement)
    for idx in OPENING_REGIONS_68:
        dy = displacement[idx, 1]
        out[idx, 1] = dy - dy.mean()
    return out


@dataclass(frozen=True)
class _Operators:
    """What :meth:`Mapping.apply` multiplies and clamps with, for one method."""

    p_op: np.ndarray | None
    basis: np.ndarray
    res: np.ndarray | None
    a_op: np.ndarray | None
    appearance_model: AppearanceModel
    src_shape: _Limits | None = None
    tgt_shape: _Limits | None = None
    src_app: _Limits | None = None
    tgt_app: _Limits | None = None


def _appearance_weight(method: str, appearance_residual: float | None,
                       rel: _ShapeRelation) -> float:
    """The weight of the appearance residuals in force (:attr:`Mapping.appearance_weight`)."""
    if appearance_residual is not None:
        return float(appearance_residual)
    if method == "map-residual" and np.isfinite(rel.one_person):
        return float(rel.one_person)
    return 0.0


def _operators(source: AAM, target: AAM, rel: _ShapeRelation, g: np.ndarray, method: str,
               residual_weight: float, appearance_residual: float | None, k: float | None,
               ellipsoid: bool) -> tuple[_Operators, np.ndarray, float]:
    """The operators of ``method`` (see :meth:`Mapping.between` for the options; ``g`` the
    (2n,) gains on the displacement), with the appearance inner products ``A_t A_s^T`` and
    the weight of the appearance residuals they use."""
    app_weight = _appearance_weight(method, appearance_residual, rel)
    a_s, a_t = source.appearance_model, target.appearance_model
    appearance_R = a_t.components.astype(np.float64) @ a_s.components.astype(np.float64).T
    build = _substitute_operators if method == "substitute" else _mapped_operators
    ops = build(source, target, rel, appearance_R, g, method, residual_weight,
                app_weight, k, ellipsoid)
    return ops, appearance_R, app_weight


def _substitute_operators(source, target, rel, appearance_R, g, method, residual_weight,
                          appearance_residual, k, ellipsoid) -> _Operators:
    """Figure 4A: the source's parameters on the source's vectors, about the target's mean."""
    ss, a_s, a_t = source.shape_model, source.appearance_model, target.appearance_model
    app_model = AppearanceModel(
        mean=a_t.mean,
        components=a_s.components,
        eigenvalues=a_s.eigenvalues,
        param_mean=a_s.param_mean,
        param_std=a_s.param_std,
        channels=a_t.channels,
    )
    limits = {}
    if k is not None:
        limits = dict(src_shape=_Limits.of(ss.param_mean, ss.param_std, k, ellipsoid),
                      src_app=_Limits.of(a_s.param_mean, a_s.param_std, k, ellipsoid))
    basis = _rotate_rows(rel.source_vectors, rel.rotation) / rel.scale * g
    return _Operators(None, basis, None, None, app_model, **limits)


def _mapped_operators(source, target, rel, appearance_R, g, method, residual_weight,
                      appearance_residual, k, ellipsoid) -> _Operators:
    """Eq. 3 (``map``), with Eq. 4's residuals added back for ``map-residual``."""
    ss, st, a_t = source.shape_model, target.shape_model, target.appearance_model
    w = residual_weight if method == "map-residual" else 0.0
    res = rel.shape_residual * (w * g) if w > 0 else None
    extra = 0
    if a_t.n_params == 0:
        # A target with no appearance modes (one photo): the driver's appearance change is
        # added to the target's texture, the source's vectors on the target's mean. Between
        # two people it carries the driver's make-up and light too (lp_d6's eyeliner drew grey
        # smudges round a London photo's eyes), but also the only closed lids a photo has:
        # left out, lp_d18's blinks were drawn half open, eye-opening amplitude fell from
        # 0.73 to 0.63 (median, 90 photo pairs), pairs meeting every goal 12 -> 2.
        a_s = source.appearance_model
        app_model = AppearanceModel(mean=a_t.mean, components=a_s.components,
                                    eigenvalues=a_s.eigenvalues, param_mean=a_s.param_mean,
                                    param_std=a_s.param_std, channels=a_t.channels)
        a_op = np.eye(a_s.n_params)
        a_t = app_model
    else:
        app_model, a_op = a_t, appearance_R
        if appearance_residual > 0:
            extended, coords = _extend_appearance(a_t, source.appearance_model, appearance_R)
            if len(coords):
                app_model, extra = extended, coords.shape[0]
                a_op = np.vstack([appearance_R, appearance_residual * coords])
    limits = {}
    if k is not None:
        # Between two models of one person the source's own expressions are that person's,
        # however far beyond the target's data they go: the target's shape limits widen with
        # the weight of one person (none at 1). lp_d3's second half opens her mouth wider
        # than her first half does; held within the first half's 3 sigma, her mapped mouths
        # opened at amplitude 0.71 (against dlib's on the real frames), tracked at 0.95.
        same = rel.one_person if np.isfinite(rel.one_person) else 0.0
        k_shape = None if same >= 1.0 else k / (1.0 - same)
        if k_shape is not None and target.info.get("one_shot"):
            k_shape *= ONE_SHOT_SHAPE_WIDEN
        limits = dict(tgt_app=_Limits.of(a_t.param_mean, a_t.param_std, k, ellipsoid, extra))
        if k_shape is not None:
            limits["tgt_shape"] = _Limits.of(st.param_mean, st.param_std, k_shape, ellipsoid)
        if res is not None:
            limits["src_shape"] = _Limits.of(ss.param_mean, ss.param_std, k, ellipsoid)
    return _Operators(rel.shape_R / rel.scale, rel.target_vectors * g, res, a_op, app_model,
                      **limits)
