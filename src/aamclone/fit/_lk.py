"""Lucas-Kanade AAM fitting: project-out and alternating (simultaneous) inverse compositional.

After Matthews & Baker, "Active Appearance Models Revisited" (IJCV 2004), and the LucasKanade AAM
algorithms of menpofit (Alabort-i-Medina, Antonakos et al.), which are the reference
implementation.

Both fitters work in **grey levels**: an RGB model's appearance is converted to luminance (the
mean and the components, ``0.299 R + 0.587 G + 0.114 B`` as ``cv2.COLOR_RGB2GRAY``) and the grey
components re-orthonormalised (weighted by the model's eigenvalues, so the grey eigenvalues are
the true variances of the grey appearance). Fitting in colour would cost three times the warp and
the products for little gain in landmark accuracy.

A fitter may work on a coarser reference frame than the model's (``n_pixels``): the model's mean
and components are resampled onto it (blurred first, so that they are not aliased). Fewer pixels
make each iteration proportionally cheaper; about 10 000 pixels lose nothing measurable in
landmark accuracy for faces of 150-300 pixels.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the centre
of the top-left pixel; images are RGB uint8 ``(H, W, 3)`` or grey ``(H, W)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from ..model import AAM, similarity_basis, similarity_scale
from ..warp import ReferenceFrame, warp_to_frame
from . import _kernels

_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float64)


@dataclass
class FitResult:
    """The outcome of fitting an AAM to one image.

    Attributes
    ----------
    points : (n, 2) float64
        The fitted model shape ``T(s0 + S p)`` in image pixels.
    pose : (2, 3) float64
        Similarity from reference-frame to image coordinates.
    p : (m,) float64
        Shape parameters (of the fitter's ``n_shape`` components; the rest are 0).
    lam : (l,) float64
        Grey-level appearance parameters of the fitter's grey appearance model (for project-out
        they are estimated once at the end, by projecting the final warped image).
    n_iterations : int
        Gauss-Newton iterations run.
    residual : float
        RMS of the error image at the last iteration, in grey levels (0..255). For project-out
        this is the error with the appearance variation projected out; for the simultaneous
        fitter, the error against the appearance-adapted template ``A0 + A lam``. Both equal the
        distance from the warped image to the appearance subspace.
    quality : float
        In [0, 1]; see :meth:`LucasKanadeFitter.quality`.
    converged : bool
        True if the last update moved the points by less than ``tol`` (RMS, image pixels).
    fit_ms : float
        Wall time of :meth:`~LucasKanadeFitter.fit`, including the grey conversion.
    """

    points: np.ndarray
    pose: np.ndarray
    p: np.ndarray
    lam: np.ndarray
    n_iterations: int
    residual: float
    quality: float
    converged: bool
    fit_ms: float


def to_grey(image: np.ndarray) -> np.ndarray:
    """A grey uint8/float32 ``(H, W)`` view or conversion of an RGB, RGBA or grey image."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        if image.dtype not in (np.uint8, np.float32):
            image = image.astype(np.float32)
        return image
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"expected an (H, W), (H, W, 3) or (H, W, 4) image, got {image.shape}")
    if image.dtype not in (np.uint8, np.float32):
        image = image.astype(np.float32)
    code = cv2.COLOR_RGB2GRAY if image.shape[2] == 3 else cv2.COLOR_RGBA2GRAY
    return cv2.cvtColor(np.ascontiguousarray(image), code)


def _weighted_basis(components: np.ndarray, eigenvalues: np.ndarray, keep: int | None):
    """Orthonormal rows spanning ``components`` (l, d), ordered by variance ``eigenvalues``."""
    if components.shape[0] == 0:
        return np.zeros((0, components.shape[1])), np.zeros(0)
    weighted = np.sqrt(np.maximum(eigenvalues, 0.0))[:, None] * components
    _, s, vt = np.linalg.svd(weighted, full_matrices=False)
    var = s**2
    ok = var > var.max() * 1e-8 if var.size and var.max() > 0 else np.zeros(var.shape, bool)
    vt, var = vt[ok], var[ok]
    if keep is not None:
        vt, var = vt[:keep], var[:keep]
    return vt, var


def _frame_gradient(frame: ReferenceFrame, vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients (k, N) along x and y of ``vectors`` (k, N) laid out on ``frame``.

    ``frame.to_image`` repeats the nearest inside value in a 2-pixel band around the mesh, so the
    central differences at the mesh border see no artificial edge.
    """
    gx = np.empty(vectors.shape, dtype=np.float32)
    gy = np.empty(vectors.shape, dtype=np.float32)
    for i, v in enumerate(vectors):
        img = frame.to_image(v, 1)[:, :, 0]
        dy, dx = np.gradient(img)
        gx[i] = frame.to_vector(dx)[:, 0]
        gy[i] = frame.to_vector(dy)[:, 0]
    return gx, gy


def _grey_appearance(aam: AAM, n_pixels: int | None
                     ) -> tuple[ReferenceFrame, np.ndarray, np.ndarray]:
    """The working frame (about ``n_pixels``, resampled from the model's; default the model's
    own) and the model's appearance mean (N,) and components (l, N) in grey levels on it."""
    am = aam.appearance_model
    c = am.channels
    n_model = aam.frame.n_pixels
    mean = am.mean.astype(np.float64).reshape(n_model, c)
    comps = am.components.astype(np.float64).reshape(am.n_params, n_model, c)
    if c == 3:
        mean, comps = mean @ _LUMA, comps @ _LUMA
    elif c == 1:
        mean, comps = mean[:, 0], comps[:, :, 0]
    else:  # pragma: no cover - the model only has 1 or 3 channels
        raise ValueError(f"unsupported channel count {c}")
    frame = aam.frame
    if n_pixels is not None and n_pixels < 0.95 * n_model:
        frame = ReferenceFrame.from_shape(aam.frame.points, aam.frame.triangles, int(n_pixels))
        sigma = 0.5 * np.sqrt(n_model / frame.n_pixels)
        stacked = _resample(aam.frame, frame, np.vstack([mean[None], comps]), sigma)
        mean, comps = stacked[0], stacked[1:]
    return frame, mean, comps


def _resample(
    src: ReferenceFrame, dst: ReferenceFrame, vectors: np.ndarray, sigma: float
) -> np.ndarray:
    """Resample appearance vectors (k, N_src) of frame ``src`` onto frame ``dst`` (k, N_dst)."""
    out = np.empty((len(vectors), dst.n_pixels), dtype=np.float64)
    for i, v in enumerate(vectors):
        img = src.to_image(v, 1)[:, :, 0]
        if sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), sigma)
        out[i] = warp_to_frame(img, src.points, dst)[:, 0]
    return out


class LucasKanadeFitter:
    """Shared precomputation of the inverse compositional fitters (use a subclass).

    Parameters
    ----------
    aam : AAM
        The model (grey or RGB).
    n_shape : int, optional
        Shape components to use (default: all of the model's).
    n_appearance : int, optional
        Grey appearance components to use (default: as many as the model has).
    n_pixels : int, optional
        Work on a reference frame of about this many pixels, resampled from the model's (default:
        the model's own frame).
    residual_level : float, optional
        The RMS residual (grey levels) of a good fit, the unit of :meth:`quality`. By default it
        is estimated from the model (see :meth:`quality`); :meth:`calibrate` measures it.
    coarse : float, optional
        Coarse-to-fine: first fit at a reference frame this fraction of the working frame's
        linear size (e.g. 0.5: a quarter of the pixels) on a Gaussian-blurred image, then at
        full size. Widens the basin of convergence for far starts (costs one image blur and the
        coarse iterations). Default None: single scale (enough when tracking).
    """

    #: Name of the algorithm, as in results tables.
    algorithm = "base"

    def __init__(
        self,
        aam: AAM,
        n_shape: int | None = None,
        n_appearance: int | None = None,
        n_pixels: int | None = None,
        residual_level: float | None = None,
        coarse: float | None = None,
    ) -> None:
        self.aam = aam
        sm = aam.shape_model
        am = aam.appearance_model
        m = sm.n_params if n_shape is None else int(min(max(n_shape, 0), sm.n_params))
        self.n_shape = m
        self._components = np.ascontiguousarray(sm.components[:m])
        self._mean = np.ascontiguousarray(sm.mean, dtype=np.float64)
        self._param_mean = np.asarray(sm.param_mean[:m], dtype=np.float64)
        self._param_std = np.asarray(sm.param_std[:m], dtype=np.float64)

        # -- grey appearance model on the working frame -----------------------------------
        frame, mean, comps = _grey_appearance(aam, n_pixels)
        self.frame = frame
        basis, eig = _weighted_basis(comps, am.eigenvalues, n_appearance)
        self.appearance_eigenvalues = eig
        self._a0 = np.ascontiguousarray(mean, dtype=np.float32)
        self._a0_spread = float(self._a0.std())  # (contrast_quality's reference)
        self._A = np.ascontiguousarray(basis, dtype=np.float32)  # (l, N)
        self.n_appearance = int(self._A.shape[0])

        # -- warp Jacobian at the base mesh: B (2n, q), q = 4 similarity + m shape ----------
        s0 = frame.points
        sim = similarity_basis(s0)
        basis_q, _ = np.linalg.qr(np.hstack([sim, self._components.T]))
        self._B = basis_q  # (2n, q), orthonormal
        self.n_params = basis_q.shape[1]
        tri = frame.triangles
        self._pixel_verts = frame.pixel_vertices
        self._pixel_bary = np.ascontiguousarray(frame.pixel_barycentric, dtype=np.float32)
        self._Bx = np.ascontiguousarray(basis_q[0::2])  # (n, q)
        self._By = np.ascontiguousarray(basis_q[1::2])

        # -- composition tables (vertex, incident triangle) --------------------------------
        n = len(s0)
        m3 = np.concatenate([s0[tri], np.ones(tri.shape + (1,))], axis=2)  # (t, 3, 3)
        minv = np.linalg.inv(m3)
        pair_tri = np.repeat(np.arange(len(tri)), 3)
        pair_corner = np.tile(np.arange(3), len(tri))
        self._pair_vertex = np.ascontiguousarray(tri.ravel(), dtype=np.int64)
        self._pair_tri = pair_tri.astype(np.int64)
        self._pair_corner = pair_corner.astype(np.int64)
        self._pair_minv = np.ascontiguousarray(minv[pair_tri, :2, :])
        self._tri = np.ascontiguousarray(tri, dtype=np.int32)
        self._delta = np.empty((n, 2))
        self._composed = np.empty((n, 2))

        # -- buffers -----------------------------------------------------------------------
        self._warped = np.empty((frame.n_pixels, 1), dtype=np.float32)

        # -- quality scale ------------------------------------------------------------------
        if residual_level is None:
            residual_level = self._default_residual_level()
        self.residual_level = float(residual_level)
        # (h, prior, their anchored step's operators), see _anchored_solve.
        self._anchored_ops: tuple | None = None
        self._precompute()
        self.coarse: LucasKanadeFitter | None = None
        if coarse is not None:
            if not 0 < coarse < 1:
                raise ValueError(f"coarse must be in (0, 1), got {coarse}")
            self.coarse = type(self)(
                aam, n_shape, n_appearance, int(self.frame.n_pixels * coarse**2), residual_level
            )
            # frame pixels of this level per pixel of the coarse level
            self._coarse_step = float(np.sqrt(self.frame.n_pixels / self.coarse.frame.n_pixels))

    # -- to be filled by subclasses -------------------------------------------------------
    def _precompute(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _iterate(self, grey: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, float]:
        """One Gauss-Newton step: the increment ``dq`` (q,) and the RMS residual before it."""
        raise NotImplementedError  # pragma: no cover - abstract

    # -- shape helpers ------------------------------------------------------------------------
    def _instance(self, p: np.ndarray) -> np.ndarray:
        return self._mean + (p @ self._components).reshape(-1, 2)

    def project_shape(
        self, points: np.ndarray, p: np.ndarray | None = None, iterations: int = 3
    ) -> tuple[np.ndarray, np.ndarray]:
        """Closest model shape to image ``points`` (n, 2): ``(transform (2, 3), p (m,))``.

        Alternates a similarity fit and a projection onto the fitter's shape components, as
        :meth:`ShapeModel.fit <aamclone.model.ShapeModel.fit>` does, warm-started from ``p``.
        """
        transform, p, _ = self._project(np.asarray(points, dtype=np.float64), p, iterations)
        return transform, p

    def _project(self, points: np.ndarray, p: np.ndarray | None, iterations: int):
        p = np.zeros(self.n_shape) if p is None else np.array(p, dtype=np.float64)
        transform = np.empty((2, 3))
        shape = np.empty_like(self._mean)
        _kernels.project_points(
            np.ascontiguousarray(points),
            self._mean,
            self._components,
            p,
            iterations,
            transform,
            shape,
        )
        return transform, p, shape

    def _compose(self, points: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The mesh of ``W(x; p) o W(x; dq)^-1`` in the image (Matthews & Baker Sec. 4.1)."""
        self._delta[:, 0] = self._Bx @ dq
        self._delta[:, 1] = self._By @ dq
        _kernels.compose_vertices(
            points,
            self._delta,
            self._pair_vertex,
            self._pair_corner,
            self._pair_minv,
            self._pair_tri,
            self._tri,
            self._composed,
        )
        return self._composed

    # -- quality -------------------------------------------------------------------------------
    def _default_residual_level(self) -> float:
        # The RMS spread of the training appearance about its mean (grey levels per pixel): a
        # converged fit on a new frame of the same person leaves a residual below it (about 0.3
        # to 1 times on our videos), a lost one several times more. At least 8 grey levels, for
        # models of very uniform faces (camera noise and unmodelled lighting alone leave that).
        eig = self.appearance_eigenvalues
        spread = np.sqrt(eig.sum() / self.frame.n_pixels) if eig.size else 0.0
        return float(max(spread, 8.0))

    def shape_distance(self, p: np.ndarray) -> float:
        """RMS Mahalanobis distance of ``p`` from the training shapes (1 = typical)."""
        if self.n_shape == 0:
            return 0.0
        std = np.where(self._param_std > 0, self._param_std, 1.0)
        z = (np.asarray(p) - self._param_mean) / std
        return float(np.sqrt(z @ z / len(z)))

    def contrast_quality(self) -> float:
        """1 when the last sampled image has a face's contrast, falling to 0 for a flat one.

        A blank or flat frame can leave a moderate residual (the mean face minus a constant),
        which alone would pass for a fit: the grey-level spread of the sampled pixels against
        that of the model's mean face tells them apart (``min(1, spread / (0.3 * mean's))``).
        """
        ref = self._a0_spread
        if ref <= 0:
            return 1.0
        spread = cv2.meanStdDev(self._warped)[1][0, 0]  # (numpy's std: 23 us, 3 us here)
        return float(min(1.0, spread / (0.3 * ref)))

    def quality(self, residual: float, p: np.ndarray) -> float:
        """How much a fit looks like a face the model knows, in [0, 1].

        ``quality = q_res * q_shape`` with

        * ``q_res = 1 / (1 + max(0, r / r_good - 1)^2)``, where ``r`` is the fit's RMS residual and
          ``r_good = residual_level`` that of a good fit (default estimated from the appearance
          eigenvalues; :meth:`calibrate` measures it on images with known landmarks). A residual
          at or below the good level scores 1, twice it 0.5, three times 0.2.
        * ``q_shape = 1 / (1 + max(0, (d - 3) / 6)^2)``, where ``d`` is the RMS Mahalanobis distance
          of ``p`` (see :meth:`shape_distance`): shapes within 3 standard deviations on average
          score 1, 9 scores 0.5. It is lenient because models built from 15 frames see few
          expressions and new ones lie far out; the residual is the main evidence.

        The default ``residual_level`` is the RMS spread of the training appearance about its
        mean, at least 8 grey levels. Measured on two videos (models of 15 frames, 10 000-pixel
        fitter): converged fits have residuals of 3-15 grey levels (quality mostly > 0.6), fits
        started half a face away or on a blank frame 35-110 (quality < 0.2).
        """
        if not np.isfinite(residual):
            return 0.0
        x = max(0.0, residual / self.residual_level - 1.0)
        q_res = 1.0 / (1.0 + x * x)
        y = max(0.0, (self.shape_distance(p) - 3.0) / 6.0)
        q_shape = 1.0 / (1.0 + y * y)
        return float(q_res * q_shape)

    def calibrate(self, images, shapes, percentile: float = 50.0) -> float:
        """Set :attr:`residual_level` to a percentile of the residuals of fits at known shapes.

        Parameters
        ----------
        images : sequence of images
        shapes : sequence of (n, 2) landmark arrays in those images
        percentile : float
            Which percentile of the residuals to take (default the median).

        Returns
        -------
        float
            The new residual level (grey levels).
        """
        res = [self.fit(im, s, max_iters=10).residual for im, s in zip(images, shapes, strict=True)]
        self.residual_level = float(max(np.percentile(res, percentile), 1.0))
        return self.residual_level

    # -- fitting --------------------------------------------------------------------------------
    def fit(
        self,
        image: np.ndarray,
        initial_points: np.ndarray,
        max_iters: int = 20,
        tol: float = 0.02,
        grey: np.ndarray | None = None,
        anchor: np.ndarray | None = None,
        anchor_weight: float | np.ndarray = 1.0,
    ) -> FitResult:
        """Fit the model to ``image`` starting from ``initial_points``.

        Parameters
        ----------
        image : (H, W, 3) RGB or (H, W) grey array
        initial_points : (n, 2) float
            Starting shape in image pixels (projected onto the model first).
        max_iters : int
            At most this many Gauss-Newton iterations (0: the start's projection onto the
            model, evaluated: its residual, appearance and quality).
        tol : float
            Stop when an update moves the points by less than this (RMS, image pixels).
        grey : (H, W) array, optional
            The image already converted to grey (skips the conversion).
        anchor : (n, 2) float, optional
            Points (image pixels) the fit is also drawn to, e.g. a landmarker's: each
            Gauss-Newton step minimises the image residual plus ``anchor_weight`` times the
            mean curvature of that residual (``trace(H) / q``) times the squared distance of the
            mesh from ``anchor`` (in the reference frame). Where the appearance model cannot
            explain the image (a tongue, teeth it never saw) the image term alone pulls the
            mesh off the face; the anchor holds it, while the image term keeps the points
            sub-pixel and steady where the landmarker's points jitter (they are whole pixels).
        anchor_weight : float or (n,) float
            Strength of the anchor, one for all points or one per point (0: none).

        Returns
        -------
        FitResult
        """
        t0 = time.perf_counter()
        if grey is None:
            grey = to_grey(image)
        initial_points = np.asarray(initial_points, dtype=np.float64)
        if initial_points.shape != self._mean.shape:
            raise ValueError(
                f"initial_points must be {self._mean.shape}, got {initial_points.shape}"
            )
        initial_points, n_coarse = self._coarse_start(image, grey, initial_points, max_iters, tol)
        transform, p, points = self._project(initial_points, None, 4)
        if max_iters <= 0:
            # No refinement: the start's projection, with its residual and appearance.
            _, residual = self._iterate(grey, points)
            return self._result(points, transform, p, n_coarse, residual, True, t0)
        anchor, weights, prior = self._anchor_terms(anchor, anchor_weight)
        points, transform, p, residual, it, converged = self._gauss_newton(
            grey, points, transform, p, max_iters, tol, anchor, weights, prior)
        return self._result(points, transform, p, it + n_coarse, residual, converged, t0)

    def _coarse_start(self, image: np.ndarray, grey: np.ndarray, initial_points: np.ndarray,
                      max_iters: int, tol: float) -> tuple[np.ndarray, int]:
        """The start for this level: ``initial_points`` fitted at the coarse level first, if
        there is one; and the coarse level's iterations (0 without one)."""
        if self.coarse is None:
            return initial_points, 0
        # Blur so that the image is sampled at the coarse frame's density without aliasing:
        # one coarse frame pixel covers ``scale * step`` image pixels.
        t, _, _ = self._project(initial_points, None, 4)
        scale = similarity_scale(t) * self._coarse_step
        sigma = 0.5 * np.sqrt(max(scale**2 - 1.0, 0.0))
        blurred = cv2.GaussianBlur(grey, (0, 0), sigma) if sigma > 0.3 else grey
        first = self.coarse.fit(image, initial_points, max_iters, 4 * tol, grey=blurred)
        return first.points, first.n_iterations

    def _anchor_terms(self, anchor: np.ndarray | None, anchor_weight: float | np.ndarray
                      ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """The anchor as points (None where it does not pull), its per-point weights and
        ``B^T W B`` (see :meth:`_anchor_prior`)."""
        if anchor is None or not np.any(np.asarray(anchor_weight) > 0):
            return None, None, None
        anchor = np.asarray(anchor, dtype=np.float64)
        if anchor.shape != self._mean.shape:
            raise ValueError(f"anchor must be {self._mean.shape}, got {anchor.shape}")
        weights, prior = self._anchor_prior(anchor_weight)
        return anchor, weights, prior

    def _gauss_newton(self, grey: np.ndarray, points: np.ndarray, transform: np.ndarray,
                      p: np.ndarray, max_iters: int, tol: float, anchor: np.ndarray | None,
                      weights: np.ndarray | None, prior: np.ndarray | None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int, bool]:
        """Iterate from ``points`` (``transform``, ``p`` their projection); returns the best
        points, their transform, ``p`` and residual, the iterations and whether it converged.

        Gauss-Newton with backtracking: the residual at the current points comes with the next
        step, so a step that made the fit worse is undone and retried at half length from the
        best points so far (no extra warps). This stops the oscillation and divergence that
        plain IC shows when the start is far or the face differs much from the training set.
        """
        best_res = np.inf
        best = (points, transform, p, None, None)
        step = 1.0
        converged = False
        it = 0
        residual = np.inf
        best_cost = np.inf
        for it in range(1, max_iters + 1):  # noqa: B007 - ``it`` is reported
            dq, residual = self._iterate(grey, points)
            if not np.all(np.isfinite(dq)) or not np.isfinite(residual):
                break
            cost = residual
            if anchor is not None:
                dq, cost = self._anchored(dq, residual, points, transform, anchor, weights, prior)
            if cost <= best_cost:
                best_cost, best_res = cost, residual
                best = (points, transform, p, dq, self._lam)
                step = min(1.0, 2.0 * step)
            else:
                points, transform, p, dq, self._lam = best
                step *= 0.5
                if step < 0.1:
                    converged = True
                    break
            composed = self._compose(points, step * dq)
            transform, p, new = self._project(composed, p, 2)
            moved = (new - points).ravel()
            change = float(np.sqrt(moved @ moved / moved.size))
            points = new
            if change < tol:
                converged = True
                break
        if not np.isfinite(residual):
            points, transform, p, _, self._lam = best
        return points, transform, p, best_res, it, converged

    def _result(self, points: np.ndarray, transform: np.ndarray, p: np.ndarray,
                n_iterations: int, residual: float, converged: bool, t0: float) -> FitResult:
        """The fit ending at ``points`` (``transform``, ``p``) with ``residual``, with the last
        iteration's appearance and its quality; ``t0`` is when the fit started."""
        return FitResult(
            points=points,
            pose=transform,
            p=p,
            lam=self._final_appearance(),
            n_iterations=n_iterations,
            residual=float(residual),
            quality=self.quality(residual, p) * self.contrast_quality(),
            converged=converged,
            fit_ms=(time.perf_counter() - t0) * 1e3,
        )

    def _final_appearance(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _gauss_newton_hessian(self) -> np.ndarray:  # pragma: no cover - abstract
        """The (q, q) Gauss-Newton matrix of the last :meth:`_iterate`."""
        raise NotImplementedError

    def _anchor_prior(self, weight) -> tuple[np.ndarray, np.ndarray]:
        """The anchor's per-point weights ``w`` (n,) and ``B^T W B`` (q, q) (``w I`` if all
        are equal: ``B`` is orthonormal), kept while the weights stay the same."""
        w = np.broadcast_to(np.asarray(weight, dtype=np.float64), (len(self._mean),))
        key = w.tobytes()
        if getattr(self, "_prior_key", None) != key:  # the same weights frame after frame
            self._prior_key = key
            self._prior = self._B.T @ (np.repeat(w, 2)[:, None] * self._B)
        return w, self._prior

    def _anchored(self, dq, residual, points, transform, anchor, w, prior):
        """The step ``dq`` of the image term alone, re-solved with the anchor's term added;
        and the cost (RMS-like, grey levels) of the image term and the anchor's together.

        In the reference frame the mesh is to move by ``-B dq`` (the inverse compositional
        update), so the anchor adds ``mu B^T W B`` to the Gauss-Newton matrix (``mu w I`` for
        one weight ``w``: ``B`` is orthonormal) and ``mu B^T W r`` to its right-hand side, with
        ``W`` the points' weights, ``mu = trace(H) / q`` and ``r`` the mesh's offset from the
        anchor mapped into the reference frame by the pose's linear part.
        """
        h = self._gauss_newton_hessian()
        mu, step_h, step_b = self._anchored_solve(h, prior)
        out = np.empty_like(dq)
        # (One compiled pass: in numpy, about a dozen small array operations an iteration.)
        wrr = _kernels.anchored_step(dq, points, anchor, transform, w, step_h, step_b, out)
        n = len(self._err)
        cost = float(np.sqrt(residual * residual + mu * wrr / n))
        return out, cost

    def _anchored_solve(self, h: np.ndarray, prior: np.ndarray
                        ) -> tuple[float, np.ndarray, np.ndarray]:
        """``mu = trace(h) / q`` and the anchored step's two operators, ``(h + mu prior)^-1 h``
        (q, q) and ``mu (h + mu prior)^-1 B^T`` (q, 2n): the step is their products with the
        image term's step and the weighted anchor offset. Kept while ``h`` and ``prior`` are
        the same arrays (project-out's Gauss-Newton matrix is fixed: one solve a model, not one
        an iteration)."""
        cached = self._anchored_ops
        if cached is not None and cached[0] is h and cached[1] is prior:
            return cached[2]
        mu = float(np.trace(h)) / len(h)
        inv = np.linalg.inv(h + mu * prior)
        ops = (mu, inv @ h, mu * (inv @ self._B.T))
        self._anchored_ops = (h, prior, ops)
        return ops


class ProjectOutFitter(LucasKanadeFitter):
    """Project-out inverse compositional AAM fitting (Matthews & Baker 2004, Sec. 4).

    The steepest descent images of the mean appearance ``A0`` are projected out of the appearance
    subspace once, so each iteration is one warp, one ``(q, N)`` matrix-vector product and the
    O(n) composition. ``lam`` is estimated once at the end by projection.

    See :class:`LucasKanadeFitter` for the parameters.
    """

    algorithm = "project-out"

    def _precompute(self) -> None:
        gx, gy = _frame_gradient(self.frame, self._a0[None].astype(np.float64))
        verts, bary = self._pixel_verts, self._pixel_bary.astype(np.float64)
        jx = np.einsum("nk,nkq->nq", bary, self._Bx[verts])  # (N, q)
        jy = np.einsum("nk,nkq->nq", bary, self._By[verts])
        sd = gx[0].astype(np.float64)[:, None] * jx + gy[0].astype(np.float64)[:, None] * jy
        a = self._A.astype(np.float64)
        sd -= a.T @ (a @ sd)
        self._sd = sd
        hessian = sd.T @ sd
        self._hessian = hessian
        self._R = np.ascontiguousarray(np.linalg.solve(hessian, sd.T), dtype=np.float32)
        self._err = np.empty(self.frame.n_pixels, dtype=np.float32)

    def _iterate(self, grey: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, float]:
        warp_to_frame(grey, points, self.frame, out=self._warped)
        np.subtract(self._warped[:, 0], self._a0, out=self._err)
        dq = self._R @ self._err
        # RMS of the error with the appearance variation projected out.
        lam = self._A @ self._err
        ss = float(self._err @ self._err) - float(lam @ lam)
        self._lam = lam
        return dq.astype(np.float64), float(np.sqrt(max(ss, 0.0) / len(self._err)))

    def _final_appearance(self) -> np.ndarray:
        return np.asarray(getattr(self, "_lam", np.zeros(self.n_appearance)), dtype=np.float64)

    def _gauss_newton_hessian(self) -> np.ndarray:
        return self._hessian


class SimultaneousFitter(LucasKanadeFitter):
    """Alternating inverse compositional AAM fitting (shape and appearance together).

    Each iteration solves the appearance exactly by projection (``lam = A^T (I(W) - A0)``), then
    takes an inverse compositional Gauss-Newton step for the shape with the appearance-adapted
    template ``A0 + A lam`` (its gradient, steepest descent images and Hessian recomputed). This is
    the alternating optimisation of Tzimiropoulos & Pantic (ICCV 2013) and menpofit's
    ``AlternatingInverseCompositional``; it reaches the accuracy of the simultaneous algorithm at
    a fraction of its cost. The Gauss-Newton terms are accumulated per vertex (O(N) work, see
    :func:`~aamclone.fit._kernels.gauss_newton_terms_tri`) instead of forming the ``(N, q)``
    steepest descent images.

    See :class:`LucasKanadeFitter` for the parameters.
    """

    algorithm = "simultaneous"

    def _precompute(self) -> None:
        vecs = np.vstack([self._a0[None], self._A]).astype(np.float64)
        gx, gy = _frame_gradient(self.frame, vecs)
        self._g0x, self._g0y = np.ascontiguousarray(gx[0]), np.ascontiguousarray(gy[0])
        self._gAx, self._gAy = np.ascontiguousarray(gx[1:]), np.ascontiguousarray(gy[1:])
        n = len(self.frame.points)
        self._vx, self._vy = np.empty(n), np.empty(n)
        self._wxx, self._wxy, self._wyy = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
        self._err = np.empty(self.frame.n_pixels, dtype=np.float32)
        self._lam = np.zeros(self.n_appearance, dtype=np.float32)
        self._acc = np.empty((len(self._tri), 33))
        self._pixel_tri = np.ascontiguousarray(self.frame.pixel_triangles, dtype=np.int32)

    def _iterate(self, grey: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, float]:
        warp_to_frame(grey, points, self.frame, out=self._warped)
        np.subtract(self._warped[:, 0], self._a0, out=self._err)
        lam = self._A @ self._err
        self._err -= lam @ self._A
        gx = self._g0x + lam @ self._gAx
        gy = self._g0y + lam @ self._gAy
        _kernels.gauss_newton_terms_tri(
            self._pixel_tri,
            self._pixel_bary,
            self._tri,
            gx,
            gy,
            self._err,
            self._acc,
            self._vx,
            self._vy,
            self._wxx,
            self._wxy,
            self._wyy,
        )
        bx, by = self._Bx, self._By
        b = bx.T @ self._vx + by.T @ self._vy
        cross = bx.T @ self._wxy @ by
        h = bx.T @ self._wxx @ bx + cross + cross.T + by.T @ self._wyy @ by
        self._lam = lam
        rms = float(np.sqrt(float(self._err @ self._err) / len(self._err)))
        self._h = h
        try:
            dq = np.linalg.solve(h, b)
        except np.linalg.LinAlgError:
            dq = np.full(self.n_params, np.nan)
        return dq, rms

    def _final_appearance(self) -> np.ndarray:
        return np.asarray(self._lam, dtype=np.float64)

    def _gauss_newton_hessian(self) -> np.ndarray:
        return self._h
