"""Put a rendered target face into a full frame of that target: a video of the target, not a mask.

A :class:`TargetScene` is prepared once per target from one real frame (image + landmarks):

* the target AAM is fitted to that frame (``AAM.project``), giving the frame's pose;
* an *extended mesh* is laid over the frame: the ``n`` face points, a ring of points around the
  face (its convex hull pushed outward, and the temples beside the brows), an outer ring and the
  image border. Every frame, the face points go to the new (cloned) shape, the ring follows the
  pose change fully and the face outline's deformation partly, and the outer ring and the
  border stay put. The whole frame is warped piecewise-affinely from the original to the new
  mesh, so jaw, neck and hair follow the face (an opening mouth moves the chin) while the far
  background stays still. Only triangles
  with a moving vertex are drawn; everything else is the original frame, unchanged.
* the target AAM's face (``A0 + A lam``) is rendered at the new shape and alpha-blended over the
  warped frame with a feathered mask, its colour matched once to the real face at the seam.

Speed: the background warp's map is computed on a 4x coarser grid and interpolated (piecewise
affine maps are linear inside the large ring triangles), then resampled by ``cv2.remap`` in fixed
point; with a still background only the person layer is resampled, in bands of rows over the
person's extent, less what the face covers (``GridWarp.over``: output byte-identical to warping
the whole frame; few, long calls, since every call hands the GIL to the other render threads);
the face uses the warp package's rasteriser with the appearance image in uint8; the appearance
``A0 + A lam`` is one pass over precomputed component images; blending touches only the face's
bounding box.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the
centre of the top-left pixel; images are ``(H, W, C)`` uint8 (RGB for colour models); a pose is a
``(2, 3)`` similarity from reference-frame pixels to image pixels. Model shapes (what
``Mapping.apply`` returns) are in reference-frame pixels.

A scene keeps preallocated work buffers: use one scene from one thread at a time.
"""

from __future__ import annotations

import copy
import hashlib
import threading
from dataclasses import dataclass, field

import cv2
import numpy as np
from numba import njit

from ..landmarks import (
    IBUG68_REGIONS,
    eye_openings,
    face_axes,
    interocular_distance,
    is_ibug68,
)
from ..model import (
    AAM,
    AAMParams,
    AppearanceModel,
    apply_transform,
    compose,
    invert_similarity,
    prepare_image,
    similarity_scale,
)
from ..warp import (
    GridWarp,
    ReferenceFrame,
    delaunay_triangles,
    rasterise,
    render_from_frame,
    row_extents,
    sample_mesh,
)
from ._blend import alpha_blend, feather_mask
from ._person import background_plate, beside_and_above_head, person_matte
from ._texture import FINE_SHARPEN, DrivingFrame, RealTexture

#: How a scene can draw the face, by name, with what each does (the command line's choices
#: and help come from here): the first is the default.
RENDERERS = {
    "texture": "the target's real pixels with its own mouths and eyes (RealTexture)",
    "aam": "the paper's rendering A0 + A lam",
}

#: With the head still, the person stays exactly put beyond this many times the head's outline
#: above the chin (and the background everywhere) ...
STILL_REACH = 1.6
#: ... and its motion ebbs away over this fraction of the face width before it.
STILL_FADE = 0.1
#: The frame's moving ring lies no farther out than this share of the way to the frame's
#: border (see _extended_mesh).
RING_ROOM = 0.6
#: The head moves only as far as the frame's mesh can follow it without tearing: a pose that
#: would fold a triangle around the face, or squash one under this fraction of its area (a
#: head pushed against the border of a tight crop), is brought back towards the frame's own
#: pose until none does. Folded, the hair beside the face was torn into streaks (lp_d3's head
#: moving 70 px towards the border of her 512 px frame).
MIN_AREA = 0.3
#: A temple's ring point lies this many face widths outside the jaw's top point, and stays at
#: least TEMPLE_GAP of its first gap outside its brow's end and the jaw's top, across the
#: face. Moved as the jaw's top below it alone, it was passed by a brow's end that the mapping
#: carried outwards (lp_d3's frame 18 onto lp_d10: the brow's end 21 px beyond it), and the
#: triangle between them folded: a jagged dark notch in the hair beside the eye.
TEMPLE_OUT = 0.03
TEMPLE_GAP = 0.5

__all__ = ["TargetScene"]


@dataclass
class _Workspace:
    face: np.ndarray  # (H, W, C) uint8, the rendered face (only its bounding box is used)
    coverage: np.ndarray  # (H, W) uint8
    alpha: np.ndarray  # (H, W) uint8
    tri_index: np.ndarray  # (H, W) int32, the face triangle of each pixel
    map_x: np.ndarray  # (H, W) float32, where each face pixel samples the appearance image
    map_y: np.ndarray  # (H, W) float32
    affines: np.ndarray  # (t, 2, 3) float64, per face triangle
    appearance: np.ndarray  # (h * w * C,) float32, the appearance laid out on the model frame
    appearance_u8: np.ndarray  # (h, w, C) uint8, the same rounded
    delta: np.ndarray  # (H, W, C) uint8, the appearance change warped into the frame, + 128
    detail_zero: np.ndarray  # (h * w * C,) float32 DETAIL_ZERO: the detail offset into uint8
    layer: np.ndarray  # (H, W, C + 1) uint8, the person layer (frame + matte) warped
    lam: np.ndarray  # (l,) float32
    points: np.ndarray  # (M, 2) float64, the extended mesh's new positions
    fading: np.ndarray | None = None  # (H, W, C) uint8, a second base while bases cross-fade

    @classmethod
    def make(cls, size, channels, n_triangles, frame_shape, n_params, mesh_points):
        h, w = size
        fh, fw = frame_shape
        return cls(
            face=np.zeros((h, w, channels), dtype=np.uint8),
            coverage=np.zeros((h, w), dtype=np.uint8),
            alpha=np.zeros((h, w), dtype=np.uint8),
            tri_index=np.full((h, w), -1, dtype=np.int32),
            map_x=np.zeros((h, w), dtype=np.float32),
            map_y=np.zeros((h, w), dtype=np.float32),
            affines=np.zeros((n_triangles, 2, 3)),
            appearance=np.zeros(fh * fw * channels, dtype=np.float32),
            appearance_u8=np.zeros((fh, fw, channels), dtype=np.uint8),
            delta=np.zeros((h, w, channels), dtype=np.uint8),
            detail_zero=np.full(fh * fw * channels, DETAIL_ZERO, dtype=np.float32),
            layer=np.zeros((h, w, channels + 1), dtype=np.uint8),
            lam=np.zeros(n_params, dtype=np.float32),
            points=np.array(mesh_points, dtype=np.float64),
        )


@njit(cache=True, nogil=True)
def _linear_combination(mean, components, weights, acc, out):
    """``out = round(clip(mean + weights @ components))`` as uint8 (``acc`` float32 scratch).

    Without BLAS: BLAS would start threads for this (1, l) x (l, M) product, which on a busy
    machine costs milliseconds; one streaming pass per component costs ~0.02 ms. With an empty
    ``out`` only ``acc`` is computed.
    """
    m = acc.shape[0]
    for j in range(m):
        acc[j] = mean[j]
    for i in range(components.shape[0]):
        w = weights[i]
        if w == 0.0:
            continue
        row = components[i]
        for j in range(m):
            acc[j] += w * row[j]
    for j in range(out.shape[0]):
        out[j] = np.uint8(min(max(acc[j] + 0.5, 0.0), 255.0))


@dataclass(frozen=True, eq=False)
class TargetScene:
    """One target frame prepared for compositing cloned faces into it; see :meth:`from_image`.

    Attributes
    ----------
    aam : AAM
        The target's model.
    image : (H, W, C) uint8
        The target frame (read-only), in the model's channels.
    points : (n, 2) float64
        The frame's landmarks.
    params : AAMParams
        The target model fitted to the frame; ``params.pose`` is the scene's :attr:`pose`.
    mesh : ReferenceFrame
        The moving part of the extended mesh at its original positions in the image (frame size
        = image size): face points first, then the ring, then the fixed points those triangles
        use.
    appearance_model : AppearanceModel
        The model whose parameters :meth:`render` takes (the target's, unless replaced with
        :meth:`with_appearance`).
    colour_gain : (C,) float64
        Per-channel gain folded into the rendered appearance (1 without colour matching).
    ring_follow : float
        How much of the face outline's deformation the ring follows (0..1).
    feather : float
        Feather radius as a fraction of the face width.
    renderer : {"texture", "aam"}
        How the face is drawn. ``"texture"`` (default): the face is this frame's own pixels
        warped to the cloned shape, with mouth and eyes from the model's exemplars
        (:class:`RealTexture`), at native resolution; the appearance parameters choose the
        exemplars (and add ``appearance_detail`` of their change). ``"aam"``: the paper's
        ``A0 + A lam`` rendering. Models without exemplars (or grey ones) render ``"aam"``.
    appearance_detail : float
        With the texture renderer: the weight of the appearance model's change from this
        frame's own parameters, ``A (lam - lam_frame)``, added to the real pixels (shading and
        creases that come with the expression; 0 leaves the real pixels as they are).
    """

    aam: AAM
    image: np.ndarray
    points: np.ndarray
    params: AAMParams
    mesh: ReferenceFrame
    appearance_model: AppearanceModel
    colour_gain: np.ndarray
    ring_follow: float
    feather: float
    renderer: str
    appearance_detail: float
    # Precomputed state, set by from_image (not constructor options).
    _lam_frame: np.ndarray = field(init=False, repr=False)  # this frame in the appearance basis
    # The appearance detail's modes, low-passed, as int16 (k, N) times a scale (k,) each: the
    # per-frame combination streams half the memory of float32 (at the precision of 1 in 32767).
    _detail_components: np.ndarray | None = field(init=False, repr=False)
    _detail_scale: np.ndarray | None = field(init=False, repr=False)
    # Around each eye: (flat indices into the detail image's pixels, weights) and the
    # portrait's eye openings (see EYE_DETAIL_FADE); None without them.
    _eye_detail: tuple[tuple[np.ndarray, np.ndarray], ...] | None = field(init=False, repr=False)
    _eye_open: np.ndarray | None = field(init=False, repr=False)
    _texture: RealTexture | None = field(init=False, repr=False)
    _layer: np.ndarray | None = field(init=False, repr=False)  # (H, W, C + 1) frame + person matte
    _plate: np.ndarray | None = field(init=False, repr=False)  # (H, W, C) without the person
    # The plate with the frame's own pixels wherever the matte is 0 (for a still head).
    _plate_still: np.ndarray | None = field(init=False, repr=False)
    _extent: tuple[np.ndarray, np.ndarray] | None = field(init=False, repr=False)  # see over
    _background: GridWarp | None = field(init=False, repr=False)  # None: exact full-resolution warp
    _image_f32: np.ndarray | None = field(init=False, repr=False)
    _to_model: np.ndarray = field(init=False, repr=False)  # image -> frame (the pose inverted)
    _ring: np.ndarray = field(init=False, repr=False)  # (K, 2) original ring points
    _temple_guard: np.ndarray = field(init=False, repr=False)  # (k, 4), see _temples
    # The mesh's triangles beyond the face, and their signed areas in the frame (MIN_AREA).
    _outer_triangles: np.ndarray = field(init=False, repr=False)
    _outer_areas: np.ndarray = field(init=False, repr=False)
    _ring_weights: np.ndarray = field(init=False, repr=False)  # (K, n) outline interpolation
    # The same for a still head: only the ring below the chin follows (the neck, the collar).
    _ring_weights_still: np.ndarray = field(init=False, repr=False)
    _pinned_still: np.ndarray | None = field(init=False, repr=False)
    _face_width: float = field(init=False, repr=False)  # face width in reference-frame pixels
    _app_mean: np.ndarray = field(init=False, repr=False)  # (h * w * C,) float32
    _app_components: np.ndarray = field(init=False, repr=False)  # (l, h * w * C) float32
    _work: _Workspace = field(init=False, repr=False)

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_image(
        cls, aam: AAM, image: np.ndarray, points: np.ndarray, *, ring: float = 0.4,
        outer: float = 1.0, n_ring: int = 16, ring_follow: float = 0.6, feather: float = 0.02,
        colour_match: bool = True, appearance_model: AppearanceModel | None = None,
        warp_step: int = 4, renderer: str = "texture", appearance_detail: float = 1.0,
        background: str = "still", person: tuple[np.ndarray, np.ndarray] | None = None,
        eye_detail_fade: bool = True, base_choice: bool = False,
    ) -> TargetScene:
        """Prepare a target frame.

        Parameters
        ----------
        aam : AAM
            The target's model.
        image : (H, W, 3) uint8
            A real frame of the target (RGB; converted to the model's channels).
        points : (n, 2)
            Its landmarks (e.g. from the dlib landmarker).
        ring, outer : float
            Distances of the moving ring and of the fixed outer ring beyond the face's convex
            hull, in face widths. Outer-ring points outside the image are dropped (the border
            points hold the frame there).
        n_ring : int
            Points per ring.
        ring_follow : float in [0, 1]
            Fraction of the face outline's (non-rigid) displacement the ring follows; the pose
            change it follows fully.
        feather : float
            Feather radius of the face mask as a fraction of the face width (0: a hard edge).
        colour_match : bool
            Fold a per-channel gain into the rendered appearance that matches the model's
            reconstruction of this frame to the real face near the mesh border.
        appearance_model : AppearanceModel, optional
            Render with this appearance basis instead of the target's (e.g.
            ``Mapping.appearance_model``); it must live on the target's reference frame.
        warp_step : int
            The background warp is computed every ``warp_step`` pixels and interpolated (see
            ``GridWarp``); 1 warps every pixel exactly with ``render_from_frame`` (slower).
        renderer : {"texture", "aam"}
            See the attribute.
        appearance_detail : float
            See the attribute.
        background : {"still", "warp"}
            ``"still"`` (default): the person (segmented once, see
            :func:`~aamclone.render.person_matte`) moves with the head and face over a
            background that stays still, pixel for pixel, uncovered parts filled from a
            background plate. ``"warp"``: the whole frame is warped with the extended mesh
            (the background near the head bends and is resampled with it).
        person : (matte, plate), optional
            With the still background, the person's matte ((H, W) uint8) and the background
            plate ((H, W, 3) uint8) of this very image, computed before (a model's
            :attr:`~aamclone.model.AAM.portrait_cache`): not segmented again (0.3 s).
        eye_detail_fade : bool
            Fade the appearance detail out around eyes as open as the portrait's (see
            EYE_DETAIL_FADE): for another person's appearance (the default); off when the
            appearance is the target's own person's, whose detail is right there.
        base_choice : bool
            With the texture renderer, draw the face itself from the target's real frame
            nearest the clone, not always this one (:attr:`RealTexture.base_choice`): for a
            target of the driver's own person.
        """
        image, points = _checked_frame(aam, image, points, ring, outer, ring_follow, renderer,
                                       background)
        params = aam.project(image, points)
        # -- the extended mesh: the face, a moving ring around it, a fixed outer ring --------
        mesh, ring_pts, weights, temple_guard = _extended_mesh(
            points, apply_transform(params.pose, aam.frame.points), image.shape[:2], ring, outer,
            n_ring)
        # -- colour match at the seam ---------------------------------------------------------
        gain = _colour_gain(aam, image, points, params) if colour_match else np.ones(aam.channels)
        image.setflags(write=False)
        app = aam.appearance_model if appearance_model is None else appearance_model
        scene = cls(aam=aam, image=image, points=points, params=params, mesh=mesh,
                    appearance_model=app, colour_gain=gain, ring_follow=float(ring_follow),
                    feather=float(feather), renderer=_renderer_for(aam, renderer),
                    appearance_detail=float(appearance_detail))
        _set_private(scene, **_appearance_state(scene, eye_detail_fade, base_choice),
                     **_person_state(scene, background, warp_step, person),
                     **_ring_state(scene, ring_pts, weights, temple_guard))
        return scene

    def with_appearance(self, appearance_model: AppearanceModel) -> TargetScene:
        """The same scene rendering with another appearance basis on the target's frame.

        E.g. ``scene.with_appearance(mapping.appearance_model)`` for the ``"substitute"``
        method, whose parameters belong to the source's appearance vectors.
        """
        app_mean, app_comps = _appearance_images(self.aam, appearance_model, self.colour_gain)
        work = _Workspace.make(self.size, self.aam.channels, len(self.aam.frame.triangles),
                               self.aam.frame.shape, appearance_model.n_params,
                               self._work.points)
        scene = copy.copy(self)
        object.__setattr__(scene, "appearance_model", appearance_model)
        _set_private(
            scene,
            _lam_frame=_project(appearance_model, self.aam, self.image, self.points),
            **_detail(None if self._detail_components is None
                      else _low_pass(self.aam.frame, app_comps[:DETAIL_MODES],
                                     self.aam.channels)),
            _texture=None if self._texture is None else self._texture.copy(
                (appearance_model.mean, appearance_model.components)),
            _app_mean=app_mean,
            _app_components=app_comps,
            _work=work,
        )
        return scene

    def __repr__(self) -> str:
        h, w = self.size
        return (f"TargetScene({w}x{h}, {len(self.mesh.points)} mesh points, "
                f"{len(self.mesh.triangles)} triangles, feather={self.feather:g}, "
                f"ring_follow={self.ring_follow:g}, colour_gain={np.round(self.colour_gain, 3)})")

    # -- per frame ---------------------------------------------------------------------------
    @property
    def pose(self) -> np.ndarray:
        """The target frame's own pose (2, 3), reference frame -> image."""
        return self.params.pose

    @property
    def size(self) -> tuple[int, int]:
        """``(height, width)`` of the frame."""
        return self.image.shape[:2]

    def extended_points(self, face: np.ndarray, pose: np.ndarray,
                        still: bool = False) -> np.ndarray:
        """New positions ``(M, 2)`` of :attr:`mesh`'s points for a face at ``face`` (image px).

        ``still``: the head keeps the frame's pose (no head motion), and the ring follows the
        face's deformation below the chin only. The returned array is the scene's work buffer
        (overwritten by the next call).
        """
        n, k = len(self.points), len(self._ring)
        out = self._work.points
        out[:n] = face
        motion = compose(pose, self._to_model)  # image -> image pose change
        rigid = apply_transform(motion, self.points)
        out[n : n + k] = apply_transform(motion, self._ring)
        if self.ring_follow > 0:
            weights = self._ring_weights_still if still else self._ring_weights
            out[n : n + k] += weights @ (face - rigid)
        if len(self._temple_guard):
            # A temple stays outside its brow's end and jaw's top (TEMPLE_GAP).
            across = face_axes(face)[0]
            least = similarity_scale(motion)
            for row, brow, side, gap in self._temple_guard:
                i = n + int(row)
                short = side * float((out[i] - face[int(brow)]) @ across) - least * gap
                if short < 0.0:
                    out[i] -= (side * short) * across
        return out

    def tear_free_pose(self, shape: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """``pose`` (2, 3), or if the frame's mesh cannot follow the head there without
        tearing (MIN_AREA), the pose nearest it on the way from the frame's own pose that it
        can (the motion's scale, angle and shift about the face, by bisection to 1/128 of
        the way).

        Triangles that the expression squashes at the frame's own pose already (a chin that
        drops past the bottom of a tight frame) do not hold the head back.
        """
        if len(self._outer_triangles) == 0:
            return pose
        centre = self.points.mean(axis=0)  # the motion is taken about the frame's face
        t = _tear_free_fraction(np.ascontiguousarray(shape, dtype=np.float64),
                                self.pose, np.ascontiguousarray(pose, dtype=np.float64),
                                centre, self._to_model, self.points, self._ring,
                                self._ring_weights, self.mesh.points, self._outer_triangles,
                                self._outer_areas, MIN_AREA)
        if t >= 1.0:
            return pose
        out = np.empty((2, 3))
        _pose_between_into(self.pose, np.asarray(pose, dtype=np.float64), t, centre[0],
                           centre[1], out)
        return out

    def render(
        self,
        shape: np.ndarray,
        lam: np.ndarray,
        pose: np.ndarray | None = None,
        out: np.ndarray | None = None,
        source: DrivingFrame | None = None,
    ) -> np.ndarray:
        """Composite a face of shape ``shape`` and appearance ``lam`` into the frame.

        Parameters
        ----------
        shape : (n, 2)
            The face in the target's reference-frame coordinates (``Mapping.apply``'s shape).
        lam : (l,)
            Parameters of :attr:`appearance_model`.
        pose : (2, 3), optional
            Reference frame -> image similarity; default the frame's own :attr:`pose` (use
            :class:`~aamclone.clone.HeadMotion` to move the head).
        out : (H, W, C) uint8, optional
            Written in place (a new array otherwise).
        source : DrivingFrame, optional
            The driving frame, its landmarks, and where its eyes look (found here if not
            given; see :attr:`uses_gaze`). With the texture renderer, a mouth unlike any of
            the target's exemplars, or opened wider than the one drawn, takes its inside
            (teeth, tongue) from here, colour-matched, rather than from stretched lips, and
            the eyes are chosen looking where the driving eyes look.

        Returns
        -------
        (H, W, C) uint8 frame.
        """
        still = pose is None
        pose = self.pose if still else self.tear_free_pose(shape, np.asarray(pose, np.float64))
        if out is None:
            out = np.empty_like(self.image)
        elif out.shape != self.image.shape or out.dtype != np.uint8:
            raise ValueError(f"out must be uint8 {self.image.shape}, got {out.dtype} {out.shape}")
        face = apply_transform(pose, np.asarray(shape, dtype=np.float64))

        # 1. Where the face goes: its triangles over its bounding box and its feathered alpha,
        # so that the frame's pass below can skip what the face covers fully.
        box, tri, alpha = self._face_coverage(face, pose)
        x0, y0, x1, y1 = box

        # 2. The whole frame follows the face: only the moving triangles are redrawn.
        self._draw_frame(face, pose, still, out, None if alpha is None else (alpha, y0, x0))
        if tri is None:
            return out  # the face is off-screen

        # 3. The face at the new shape, into the face's bounding box of the work buffers.
        face_crop = self._draw_face(shape, lam, pose, face, tri, box, source)
        # 4. Feathered blend, so the face has no visible edge.
        alpha_blend(out[y0:y1, x0:x1], face_crop, alpha)
        return out

    def _face_coverage(self, face: np.ndarray, pose: np.ndarray
                       ) -> tuple[tuple[int, int, int, int], np.ndarray | None, np.ndarray | None]:
        """The face's bounding box ``(x0, y0, x1, y1)`` in the frame (``face``: its points in
        image pixels, at ``pose``), the face triangle of each of its pixels and its feathered
        alpha (both None when the box is empty: the face is off-screen)."""
        work = self._work
        h, w = self.size
        x0, y0 = np.maximum(np.floor(face.min(axis=0)).astype(int) - 1, 0)
        x1 = max(min(int(np.ceil(face[:, 0].max())) + 2, w), x0)
        y1 = max(min(int(np.ceil(face[:, 1].max())) + 2, h), y0)
        tri = alpha = None
        if x1 > x0 and y1 > y0:
            tri = rasterise(face, self.aam.frame.triangles, x0, y0, work.tri_index[y0:y1, x0:x1])
            cov = work.coverage[y0:y1, x0:x1]
            cv2.compare(tri, -1, cv2.CMP_GT, dst=cov)  # 255 where a triangle covers the pixel
            scale = similarity_scale(pose)
            radius = int(round(self.feather * self._face_width * scale))  # 0: hard edge
            alpha = feather_mask(cov, radius, out=work.alpha[y0:y1, x0:x1])
        return (x0, y0, x1, y1), tri, alpha

    def _draw_frame(self, face: np.ndarray, pose: np.ndarray, still: bool, out: np.ndarray,
                    covered: tuple[np.ndarray, int, int] | None) -> None:
        """Draw the frame into ``out`` with the extended mesh following the face (image pixels,
        at ``pose``; ``still``: the frame's own pose); ``covered`` is the face's alpha and its
        box's corner ``(alpha, y0, x0)``, which the person layer's pass may skip.

        With a still background, only the person layer moves, over the background plate
        (which is the frame itself wherever the person is not): only the bands of rows the
        person can reach are resampled, less the pixels the face will cover.
        """
        work = self._work
        moved = self.extended_points(face, pose, still)
        if self._layer is not None:
            np.copyto(out, self.image)
            # The plate is inpainted over the matte grown a little: a soft edge (or a halo the
            # matte missed) left in it would trail behind a moving head as a ghost outline.
            # A still head uncovers no background, which then stays the frame's, pixel for
            # pixel, where the jaw or cheeks move the hair beside them.
            plate = self._plate_still if still else self._plate
            self._background.over(self._layer, plate, moved, out, self._extent,
                                  work.layer, covered,
                                  self._pinned_still if still else None)
        elif self._background is not None:
            self._background(self.image, moved, out)
        else:
            np.copyto(out, self.image)
            render_from_frame(self._image_f32, self.mesh, moved, out)

    def _draw_face(self, shape: np.ndarray, lam: np.ndarray, pose: np.ndarray,
                   face: np.ndarray, tri: np.ndarray, box: tuple[int, int, int, int],
                   source: DrivingFrame | None) -> np.ndarray:
        """Draw the face of ``shape`` (model frame; ``face`` in the image, at ``pose``) and
        appearance ``lam`` into its ``box`` of the work buffers, by render_from_frame's method
        (its rasteriser and per-pixel affine map) in uint8; returns that part of the buffer."""
        work, frame = self._work, self.aam.frame
        x0, y0, x1, y1 = box
        mx, my = work.map_x[y0:y1, x0:x1], work.map_y[y0:y1, x0:x1]
        face_crop = work.face[y0:y1, x0:x1]
        if self._texture is None:
            # The paper's A0 + A lam, laid out on the reference frame.
            work.lam[:] = lam
            _linear_combination(self._app_mean, self._app_components, work.lam,
                                work.appearance, work.appearance_u8.reshape(-1))
            sample_mesh(work.appearance_u8, frame.points, face, frame.triangles, tri, x0, y0,
                        face_crop, work.affines, mx, my)
            return face_crop
        # The frame's own face (or, for one person, the target's real frame nearest the
        # clone, see RealTexture.choose_base), warped from its landmarks in one
        # resampling (bilinear, of its upsampled copy) ...
        shape64 = np.asarray(shape, dtype=np.float64)
        bases, weights = self._texture.choose_base(shape64)
        lam_base = self._draw_bases(bases, weights, face, tri, x0, y0, face_crop, mx, my)
        if self.appearance_detail > 0:
            # ... plus the appearance model's change from the frame's own parameters ...
            self._add_detail(lam, lam_base, shape64, face, tri, box, face_crop)
        # ... with the exemplars' mouth and eyes where the clone calls for them.
        self._texture.draw(face, shape64, lam, pose, tri, x0, y0, face_crop, source)
        return face_crop

    def _add_detail(self, lam: np.ndarray, lam_base: np.ndarray, shape: np.ndarray,
                    face: np.ndarray, tri: np.ndarray, box: tuple[int, int, int, int],
                    face_crop: np.ndarray) -> None:
        """Add :attr:`appearance_detail` of the appearance model's change from the drawn
        bases' parameters ``lam_base`` to ``lam`` into ``face_crop`` (the face's ``box``)."""
        work, frame = self._work, self.aam.frame
        x0, y0, x1, y1 = box
        mx, my = work.map_x[y0:y1, x0:x1], work.map_y[y0:y1, x0:x1]
        k = len(self._detail_components)
        work.lam[:k] = ((np.asarray(lam)[:k] - lam_base[:k])
                        * (self.appearance_detail * self._detail_scale))
        # In uint8 about DETAIL_ZERO, for bilinear resampling in fixed point (float32
        # images are resampled in floating point: 4x slower).
        _linear_combination(work.detail_zero, self._detail_components, work.lam[:k],
                            work.appearance, work.appearance_u8.reshape(-1))
        if self._eye_detail is not None:
            self._fade_eye_detail(shape, work.appearance_u8)
        delta = work.delta[y0:y1, x0:x1]
        sample_mesh(work.appearance_u8, frame.points, face, frame.triangles, tri, x0, y0,
                    delta, work.affines, mx, my, border_value=DETAIL_ZERO)
        # face + delta - DETAIL_ZERO, saturated (exact in addWeighted's arithmetic; 0
        # where no triangle covers, whose delta is the border value).
        cv2.addWeighted(face_crop, 1.0, delta, 1.0, -DETAIL_ZERO, dst=face_crop)

    def _draw_bases(self, bases: np.ndarray, weights: np.ndarray, face: np.ndarray,
                    tri: np.ndarray, x0: int, y0: int, out: np.ndarray, map_x: np.ndarray,
                    map_y: np.ndarray) -> np.ndarray:
        """Draw the face from the texture's ``bases`` with ``weights`` (several: a
        cross-fade) into ``out``, the face's box at ``(x0, y0)`` (``map_x``, ``map_y`` its
        scratch maps); returns the bases' appearance parameters, so weighted."""
        work, frame = self._work, self.aam.frame
        h, w = tri.shape
        lam = np.zeros_like(self._lam_frame)
        done = 0.0
        for i, (b, wt) in enumerate(zip(bases, weights, strict=True)):
            image, points, lam_b = self._texture.base_frame(int(b))
            if b == 0 or lam_b is None:  # the portrait as the scene measured it
                lam_b = self._lam_frame
            lam += float(wt) * lam_b
            if i == 0:
                dst = out
            else:
                if work.fading is None:
                    work.fading = np.zeros_like(work.face)
                dst = work.fading[y0:y0 + h, x0:x0 + w]
            sample_mesh(image, points, face, frame.triangles, tri, x0, y0, dst, work.affines,
                        map_x, map_y, cv2.INTER_LINEAR)
            self._texture.slide_lids(face, image, points, x0, y0, dst)
            if i > 0:  # out = the bases so far, and this one, by their weights
                cv2.addWeighted(out, done / (done + wt), dst, wt / (done + wt), 0.0, dst=out)
            done += float(wt)
        return lam

    def _fade_eye_detail(self, shape: np.ndarray, detail: np.ndarray) -> None:
        """Fade the appearance change ``detail`` ((h, w, C) uint8 about DETAIL_ZERO, on the
        model frame) out around each eye as far as the clone's eye (``shape``) is open."""
        opens = eye_openings(shape) / np.maximum(self._eye_open, 1e-6)
        lo, hi = EYE_DETAIL_FADE
        flat = detail.reshape(-1, detail.shape[-1])
        for (idx, weight), ratio in zip(self._eye_detail, opens, strict=True):
            fade = min(max((float(ratio) - lo) / (hi - lo), 0.0), 1.0)
            if fade > 0.0:
                _fade_towards_zero(flat, idx, weight, fade)

    @property
    def uses_gaze(self) -> bool:
        """Whether where the driving eyes look matters to this scene's renders (its texture
        chooses eye regions by it, or turns a photo's irises): worth finding for
        :class:`DrivingFrame`."""
        return self._texture is not None and (self._texture.uses_gaze
                                              or self._texture.turns_irises)

    @property
    def turns_irises(self) -> bool:
        """Whether this scene turns a photo's irises as the driving eyes turn (see
        :data:`~aamclone.render.IRIS_TURN`): the driver's rest gaze is worth keeping."""
        return self._texture is not None and self._texture.turns_irises

    @property
    def person_matte(self) -> np.ndarray | None:
        """The person's matte over the frame, ``(H, W)`` uint8 (0: background, which stays
        still), with the still background; None when the whole frame is warped."""
        return None if self._layer is None else self._layer[..., -1]

    @property
    def texture(self) -> RealTexture | None:
        """The real-texture renderer's state (None with the ``"aam"`` renderer)."""
        return self._texture

    def reconstruct(self, out: np.ndarray | None = None) -> np.ndarray:
        """The frame re-rendered from its own fitted parameters (a near-identity composite)."""
        if self.appearance_model is not self.aam.appearance_model:
            raise ValueError("reconstruct needs the scene's own appearance model")
        return self.render(
            self.aam.shape_model.instance(self.params.p), self.params.lam, None, out
        )


# -- helpers ---------------------------------------------------------------------------------

def _still_mask(matte: np.ndarray, points: np.ndarray) -> np.ndarray:
    """What stays exactly still with the head still: the background (``matte`` 0), and the
    hair and shoulders beside and above the head farther than STILL_REACH times its outline
    (they hang from a scalp that does not move; the neck below the chin may follow the jaw)."""
    return (matte == 0) | beside_and_above_head(points, matte.shape, STILL_REACH)


def _set_private(scene: TargetScene, **state) -> None:
    """Set a (frozen) scene's precomputed state, once, as it is made."""
    for name, value in state.items():
        object.__setattr__(scene, name, value)


def _checked_frame(aam: AAM, image: np.ndarray, points: np.ndarray, ring: float, outer: float,
                   ring_follow: float, renderer: str, background: str
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The frame in the model's channels (uint8) and its points (float64), after checking
    them and :meth:`TargetScene.from_image`'s options (ValueError)."""
    if background not in ("still", "warp"):
        raise ValueError(f"background must be 'still' or 'warp', got {background!r}")
    if renderer not in RENDERERS:
        raise ValueError(f"renderer must be one of {tuple(RENDERERS)}, got {renderer!r}")
    image = np.ascontiguousarray(prepare_image(image, aam.channels))
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {image.dtype}")
    points = np.asarray(points, dtype=np.float64)
    if points.shape != (aam.n_points, 2):
        raise ValueError(f"points must be ({aam.n_points}, 2), got {points.shape}")
    if not 0.0 <= ring_follow <= 1.0:
        raise ValueError(f"ring_follow must be in [0, 1], got {ring_follow}")
    if not 0 < ring < outer:
        raise ValueError(f"need 0 < ring < outer, got ring={ring}, outer={outer}")
    return image, points


def _renderer_for(aam: AAM, renderer: str) -> str:
    """The renderer a scene of ``aam`` uses when ``renderer`` is asked for: models without
    exemplars (or grey ones) render ``"aam"``."""
    return "texture" if renderer == "texture" and aam.exemplars is not None \
        and aam.channels == 3 else "aam"


def _appearance_state(scene: TargetScene, eye_detail_fade: bool, base_choice: bool) -> dict:
    """The scene's precomputed state for drawing the face: the appearance laid out on the
    model's frame, the work buffers, the real texture (with the texture renderer), the
    frame's own appearance parameters and the appearance detail (see
    :meth:`TargetScene.from_image` for the options)."""
    aam, app, image, points = scene.aam, scene.appearance_model, scene.image, scene.points
    c = aam.channels
    app_mean, app_comps = _appearance_images(aam, app, scene.colour_gain)
    texture = None
    if scene.renderer == "texture":
        # (It resamples the frame's face from its own upsampled copy, see FineImage.)
        texture = RealTexture(aam.frame, aam.exemplars, image, points,
                              (app.mean, app.components),
                              sharpen=FINE_SHARPEN if _borrows_modes(aam) else 0.0)
        texture.base_choice = bool(base_choice)
    detail = texture is not None and scene.appearance_detail > 0
    detail_comps = None
    if detail:
        detail_comps = _low_pass(aam.frame, app_comps[:DETAIL_MODES], c)
        if _borrows_modes(aam):  # the driver's modes (one photo)
            if c == 3:
                detail_comps = _in_own_colour(detail_comps, texture.base_faces[0])
            detail_comps = _faded_at_outline(detail_comps, aam.frame, c)
            detail_comps = _without_shading(detail_comps, aam.frame, c)
    return {
        "_lam_frame": (scene.params.lam.astype(np.float32) if app is aam.appearance_model
                       else _project(app, aam, image, points)),
        **_detail(detail_comps),
        **_eye_detail(aam, scene.params.p, eye_detail_fade and detail),
        "_texture": texture,
        "_face_width": float(np.ptp(aam.frame.points[:, 0])),
        "_app_mean": app_mean,
        "_app_components": app_comps,
        "_work": _Workspace.make(scene.size, c, len(aam.frame.triangles), aam.frame.shape,
                                 app.n_params, scene.mesh.points),
    }


def _person_state(scene: TargetScene, background: str, warp_step: int,
                  person: tuple[np.ndarray, np.ndarray] | None) -> dict:
    """The scene's precomputed state for drawing the frame around the face: the background
    warp (None: the exact full-resolution warp), and with the still background the person
    layer over its plate (see :meth:`TargetScene.from_image` for the options)."""
    image, points, mesh = scene.image, scene.points, scene.mesh
    layer = plate = None
    if background == "still" and warp_step > 1:
        layer, plate = _person_layer(image, points, person)
    background_warp = None if warp_step <= 1 else GridWarp(
        mesh.points, mesh.triangles, scene.size, int(warp_step),
        # A person layer over a plate may stay put where it moves less than a quarter
        # pixel (the resampled box shrinks to the part that visibly moves).
        eps=0.25 if layer is not None else None,
    )
    return {
        "_layer": layer,
        "_plate": plate,
        "_plate_still": None if layer is None else np.ascontiguousarray(
            np.where(layer[..., -1:] == 0, image, plate)),
        # Rows' columns where the person is or the plate differs from the frame: the
        # layer's pass touches only those (and what the motion brings within reach).
        "_extent": None if layer is None else row_extents(
            (layer[..., -1] > 0) | (plate != image).any(axis=2)),
        "_background": background_warp,
        "_image_f32": image.astype(np.float32) if warp_step <= 1 else None,
        # With the head still, the person's outline does not move either (nor, see
        # _ring_state, the hair beside and above the face): the warp is pinned at every
        # background pixel, which then stays the frame's exactly (the jaw's motion fades
        # out over STILL_FADE face widths before the hair's or shoulders' edge).
        "_pinned_still": None if layer is None else background_warp.pinned(
            _still_mask(layer[..., -1], points), STILL_FADE * float(np.ptp(points[:, 0]))),
    }


def _ring_state(scene: TargetScene, ring_pts: np.ndarray, weights: np.ndarray,
                temple_guard: np.ndarray) -> dict:
    """The scene's precomputed state for moving the extended mesh: the ring's points
    ``ring_pts`` and how they follow the face outline (``weights``, see
    :func:`_extended_mesh`), the temples' guard, the triangles beyond the face and the
    inverted pose."""
    points = scene.points
    return {
        "_to_model": invert_similarity(scene.pose),
        "_ring": ring_pts,
        "_temple_guard": temple_guard,
        **_outer_triangles(scene.mesh, len(points)),
        # Ring point i follows ring_follow x the outline's (non-rigid) displacement. (Not
        # following it above the nose kept hair above the face still when the brows rise,
        # but lowered lp_d19's self-reenactment gap from 0.41 to 0.34: measured, undone.)
        "_ring_weights": weights * scene.ring_follow,
        # With the head still, hair beside and above the face hangs from the scalp, which
        # does not move: a jaw that opens would otherwise drag it (and the background
        # it hangs over would change).
        "_ring_weights_still": weights * scene.ring_follow
        * (ring_pts[:, 1] > points[:, 1].max())[:, None],
    }


def _outer_triangles(mesh: ReferenceFrame, n_face: int) -> dict:
    """The scene's ``_outer_triangles`` (those of ``mesh`` with a point beyond the first
    ``n_face``) and ``_outer_areas`` (their signed areas, as :func:`_squashed_count`
    computes them)."""
    t = mesh.triangles[(mesh.triangles >= n_face).any(axis=1)]
    p = mesh.points
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    keep = np.abs(area) > 1e-6  # (a degenerate triangle has no area to lose)
    return {"_outer_triangles": np.ascontiguousarray(t[keep]), "_outer_areas": area[keep]}


def _room(points: np.ndarray, directions: np.ndarray, w: int, h: int) -> np.ndarray:
    """Distance (k,) from each of ``points`` along its unit direction to the frame's border
    (0 for a point outside the frame)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(directions[:, 0] > 0, (w - 1 - points[:, 0]) / directions[:, 0],
                      np.where(directions[:, 0] < 0, -points[:, 0] / directions[:, 0], np.inf))
        ty = np.where(directions[:, 1] > 0, (h - 1 - points[:, 1]) / directions[:, 1],
                      np.where(directions[:, 1] < 0, -points[:, 1] / directions[:, 1], np.inf))
    return np.maximum(np.minimum(tx, ty), 0.0)


@njit(cache=True, nogil=True)
def _pose_between_into(a, b, t, cx, cy, out):
    """The pose ``t`` of the way from ``a`` to ``b`` (2, 3 each) into ``out``: the motion
    between them (an image similarity) taken about ``(cx, cy)`` (image pixels), its scale
    geometrically and its angle and shift linearly, after ``a``."""
    # m = b a^-1
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    i00, i01, i10, i11 = a[1, 1] / det, -a[0, 1] / det, -a[1, 0] / det, a[0, 0] / det
    i02 = -(i00 * a[0, 2] + i01 * a[1, 2])
    i12 = -(i10 * a[0, 2] + i11 * a[1, 2])
    m00 = b[0, 0] * i00 + b[0, 1] * i10
    m01 = b[0, 0] * i01 + b[0, 1] * i11
    m02 = b[0, 0] * i02 + b[0, 1] * i12 + b[0, 2]
    m10 = b[1, 0] * i00 + b[1, 1] * i10
    m11 = b[1, 0] * i01 + b[1, 1] * i11
    m12 = b[1, 0] * i02 + b[1, 1] * i12 + b[1, 2]
    scale = abs(m00 * m11 - m01 * m10) ** 0.5
    angle = np.arctan2(m10, m00)
    sx = m00 * cx + m01 * cy + m02 - cx
    sy = m10 * cx + m11 * cy + m12 - cy
    st = scale ** t
    ca, sa = st * np.cos(t * angle), st * np.sin(t * angle)
    tx = cx - (ca * cx - sa * cy) + t * sx
    ty = cy - (sa * cx + ca * cy) + t * sy
    for r in range(2):
        out[0, r] = ca * a[0, r] - sa * a[1, r]
        out[1, r] = sa * a[0, r] + ca * a[1, r]
    out[0, 2] = ca * a[0, 2] - sa * a[1, 2] + tx
    out[1, 2] = sa * a[0, 2] + ca * a[1, 2] + ty


@njit(cache=True, nogil=True)
def _squashed_count(shape, pose, to_model, points, ring, weights, tris, areas, min_area,
                    moved, skip, flags):
    """How many triangles ``tris`` (those not ``skip``) a face of ``shape`` at ``pose`` folds
    or squashes under ``min_area`` of their ``areas``, with :meth:`TargetScene.extended_points`
    (not still) into ``moved`` (its fixed points already there); each one's verdict into
    ``flags``."""
    n, k = shape.shape[0], ring.shape[0]
    for i in range(n):
        x, y = shape[i, 0], shape[i, 1]
        moved[i, 0] = pose[0, 0] * x + pose[0, 1] * y + pose[0, 2]
        moved[i, 1] = pose[1, 0] * x + pose[1, 1] * y + pose[1, 2]
    m00 = pose[0, 0] * to_model[0, 0] + pose[0, 1] * to_model[1, 0]
    m01 = pose[0, 0] * to_model[0, 1] + pose[0, 1] * to_model[1, 1]
    m02 = pose[0, 0] * to_model[0, 2] + pose[0, 1] * to_model[1, 2] + pose[0, 2]
    m10 = pose[1, 0] * to_model[0, 0] + pose[1, 1] * to_model[1, 0]
    m11 = pose[1, 0] * to_model[0, 1] + pose[1, 1] * to_model[1, 1]
    m12 = pose[1, 0] * to_model[0, 2] + pose[1, 1] * to_model[1, 2] + pose[1, 2]
    for j in range(k):
        x, y = ring[j, 0], ring[j, 1]
        rx = m00 * x + m01 * y + m02
        ry = m10 * x + m11 * y + m12
        for i in range(n):
            w = weights[j, i]
            if w != 0.0:
                px, py = points[i, 0], points[i, 1]
                rx += w * (moved[i, 0] - (m00 * px + m01 * py + m02))
                ry += w * (moved[i, 1] - (m10 * px + m11 * py + m12))
        moved[n + j, 0] = rx
        moved[n + j, 1] = ry
    count = 0
    for t in range(tris.shape[0]):
        flags[t] = False
        if skip[t]:
            continue
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        area = ((moved[b, 0] - moved[a, 0]) * (moved[c, 1] - moved[a, 1])
                - (moved[c, 0] - moved[a, 0]) * (moved[b, 1] - moved[a, 1]))
        if area / areas[t] < min_area:
            flags[t] = True
            count += 1
    return count


@njit(cache=True, nogil=True)
def _tear_free_fraction(shape, pose0, pose1, centre, to_model, points, ring, weights,
                        mesh_points, tris, areas, min_area):
    """The share (1: all) of the way from ``pose0`` to ``pose1`` the head can go without a
    triangle beyond the face folding or squashing (see :meth:`TargetScene.tear_free_pose`)."""
    moved = mesh_points.copy()
    m = tris.shape[0]
    none = np.zeros(m, np.bool_)
    own = np.zeros(m, np.bool_)
    flags = np.zeros(m, np.bool_)
    if _squashed_count(shape, pose1, to_model, points, ring, weights, tris, areas, min_area,
                       moved, none, flags) == 0:
        return 1.0
    _squashed_count(shape, pose0, to_model, points, ring, weights, tris, areas, min_area,
                    moved, none, own)
    if not (flags & ~own).any():
        return 1.0  # only what the expression squashes at the frame's own pose
    pose = np.empty((2, 3))
    lo, hi = 0.0, 1.0
    for _ in range(7):
        mid = 0.5 * (lo + hi)
        _pose_between_into(pose0, pose1, mid, centre[0], centre[1], pose)
        if _squashed_count(shape, pose, to_model, points, ring, weights, tris, areas,
                           min_area, moved, own, flags) > 0:
            hi = mid
        else:
            lo = mid
    return lo


def _extended_mesh(points: np.ndarray, model_points: np.ndarray, size: tuple[int, int],
                   ring: float, outer: float, n_ring: int):
    """The frame's mesh: the face ``points``, a ring ``ring`` face widths beyond their hull and
    the temples (:func:`_temples`; both move with the face), an outer ring at ``outer`` widths
    and the frame's border (both fixed). Each ring point lies no farther out than RING_ROOM of
    the way to the border. Triangulated with the face points at ``model_points`` (the model's
    mesh in the frame), so that the face triangles are the model's own. Returns the mesh, the
    ring's points, their outline interpolation weights (K, n) and the temples' guard
    (:func:`_temples`).

    (A ring at or beyond the border of a tight frame folded its triangles as soon as the face
    moved towards it, and tore the hair beside the face. A second ring, close to the face and
    moving with its outline, was tried too: the London photo pairs' median error ratio rose
    0.92 -> 0.98, its thin triangles squashed by a smile, and lp_d3 needs only this one.)
    """
    from scipy.spatial import ConvexHull  # (see delaunay_triangles: imported when used)

    h, w = size
    hull = ConvexHull(points)
    hull_idx = hull.vertices  # counter-clockwise in (x, y)
    centre = points.mean(axis=0)
    width = float(np.ptp(points[:, 0]))
    along, weights = _resample_outline(points, hull_idx, n_ring)
    out_dir = along - centre
    out_dir /= np.linalg.norm(out_dir, axis=1, keepdims=True)
    room = _room(along, out_dir, w, h)
    ring_pts = along + np.minimum(ring * width, RING_ROOM * room)[:, None] * out_dir
    temples, temple_weights, guard = _temples(points)
    guard[:, 0] += len(ring_pts)  # (rows of the whole ring)
    ring_pts = np.vstack([ring_pts, temples])
    weights = np.vstack([weights, temple_weights])
    outer_pts = along + outer * width * out_dir
    inside = (
        (outer_pts[:, 0] > 1) & (outer_pts[:, 0] < w - 2)
        & (outer_pts[:, 1] > 1) & (outer_pts[:, 1] < h - 2)
    )
    fixed = np.vstack([outer_pts[inside], _border_points(w, h)])
    n, k = len(points), len(ring_pts)
    original = np.vstack([points, ring_pts, fixed])
    # Triangulate with the face points where the model's mesh puts them (the reference
    # frame's topology), so the face triangles are the model's own and stay valid as
    # the expression changes.
    layout = original.copy()
    layout[:n] = model_points
    tri = delaunay_triangles(layout)
    moving = (tri < n + k).any(axis=1)
    tri = tri[moving]
    used_fixed = np.unique(tri[tri >= n + k])
    remap = np.full(len(original), -1, dtype=np.int64)
    remap[: n + k] = np.arange(n + k)
    remap[used_fixed] = n + k + np.arange(len(used_fixed))
    mesh_pts = np.vstack([original[: n + k], original[used_fixed]])
    mesh = ReferenceFrame(mesh_pts, remap[tri].astype(np.int32), (h, w))
    return mesh, ring_pts, weights, guard


def _temples(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sides of the head at the brows' height, which the frame's mesh moves as the jaw's
    top points below them (ring points close to the face): ``(k, 2)`` points, one a side of a
    68-point face (none for other schemes, or where that point would not lie beside the brow's
    end, or not above the jaw's top), their weights ``(k, n)`` (see :func:`_resample_outline`),
    and rows ``(2 k, 4)`` of (temple, its brow's end or its jaw's top, the outward side: -1
    or 1, the least gap between the two across the face, frame pixels; see TEMPLE_GAP).

    A turned face's outline shifts sideways against its brows and eyes (lp_d3 turned: the jaw's
    top 0.10-0.13 face widths, the brows' ends 0.01); without these points the hair beside the
    temple moved as the outline's hull between the jaw's top and the brow's end, and stepped
    out sideways at the ear's height (lp_d6 as lp_d3's target).
    """
    n = len(points)
    out, rows, guard = [], [], []
    if is_ibug68(n):
        p = np.asarray(points, dtype=np.float64)
        across, down = face_axes(p)
        width = float(np.ptp(p[:, 0]))
        for jaw, brow, outward in ((0, 17, -1.0), (16, 26, 1.0)):
            above = -float((p[brow] - p[jaw]) @ down)
            # (a little outside the jaw's top: straight above it, the triangle down to the
            # next point of the jaw was a sliver that folded as the jaw moved out, lp_d20's)
            temple = p[jaw] - above * down + outward * TEMPLE_OUT * width * across
            gap = outward * float((temple - p[brow]) @ across)
            # (none on the jaw's top point, where the brow's end is as low as it: lp_d19's
            # was 0.6 px above it)
            if gap > 0.02 * width and above > 0.05 * width:
                out.append(temple)
                rows.append(np.eye(n)[jaw])
                guard.append((len(out) - 1, brow, outward, TEMPLE_GAP * gap))
                guard.append((len(out) - 1, jaw, outward, TEMPLE_GAP * TEMPLE_OUT * width))
    return (np.reshape(out, (-1, 2)), np.reshape(rows, (-1, n)),
            np.reshape(np.asarray(guard, dtype=np.float64), (-1, 4)))


def _person_layer(image: np.ndarray, points: np.ndarray,
                  person: tuple[np.ndarray, np.ndarray] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The frame with its person matte as a last channel, and the background plate (the frame
    with the person inpainted away), for a person that moves over a still background.

    The segmentation (GrabCut and inpainting, 0.3 s a target) is a function of the frame and
    its points only: ``person`` (matte, RGB plate) when it was computed before, else it is
    kept for the last few frames (the sessions of ``compare``, one a method, and the jobs of
    a batch worker reuse it). The caller gets its own copies.
    """
    c = image.shape[2]
    if person is not None and c == 3:  # (a grey frame's plate is its own grey, not red)
        matte, plate = person
        if matte.shape != image.shape[:2] or plate.shape[:2] != image.shape[:2]:
            raise ValueError(f"the person's matte {matte.shape} and plate {plate.shape} are "
                             f"not of this image {image.shape}")
        return (np.ascontiguousarray(np.dstack([image, matte])),
                np.ascontiguousarray(plate[:, :, :c]))
    key = (image.shape, image.dtype.str, hashlib.sha1(np.ascontiguousarray(image)).digest(),
           np.asarray(points, dtype=np.float64).tobytes())
    with _PERSON_LOCK:
        hit = _PERSON_CACHE.get(key)
    if hit is None:
        rgb = image if c == 3 else np.repeat(image, 3, axis=2)
        matte = person_matte(rgb, points)
        plate = np.ascontiguousarray(background_plate(rgb, matte)[:, :, :c])
        hit = (np.ascontiguousarray(np.dstack([image, matte])), plate)
        with _PERSON_LOCK:
            _PERSON_CACHE[key] = hit
            while len(_PERSON_CACHE) > _PERSON_CACHE_SIZE:
                _PERSON_CACHE.pop(next(iter(_PERSON_CACHE)))
    return hit[0].copy(), hit[1].copy()


_PERSON_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
_PERSON_CACHE_SIZE = 8
_PERSON_LOCK = threading.Lock()


def _resample_outline(
    points: np.ndarray, hull_idx: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """``k`` points evenly spaced along the closed hull polygon, and their weights ``(k, n)``.

    Row ``i`` of the weights interpolates the hull vertices on either side, so that
    ``weights @ displacement`` is the outline's displacement at sample ``i``.
    """
    poly = points[hull_idx]
    nxt = np.roll(np.arange(len(poly)), -1)
    seg = np.linalg.norm(poly[nxt] - poly, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(k) * (cum[-1] / k)
    j = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(poly) - 1)
    t = (s - cum[j]) / np.where(seg[j] > 0, seg[j], 1.0)
    along = poly[j] * (1 - t)[:, None] + poly[nxt[j]] * t[:, None]
    weights = np.zeros((k, len(points)))
    rows = np.arange(k)
    np.add.at(weights, (rows, hull_idx[j]), 1 - t)
    np.add.at(weights, (rows, hull_idx[nxt[j]]), t)
    return along, weights


def _border_points(w: int, h: int, per_side: int = 4) -> np.ndarray:
    """Points on the image border (corners included), ``per_side`` intervals a side."""
    xs = np.linspace(0, w - 1, per_side + 1)
    ys = np.linspace(0, h - 1, per_side + 1)
    top = np.stack([xs, np.zeros_like(xs)], axis=1)
    bottom = np.stack([xs, np.full_like(xs, h - 1)], axis=1)
    left = np.stack([np.zeros_like(ys[1:-1]), ys[1:-1]], axis=1)
    right = np.stack([np.full_like(ys[1:-1], w - 1), ys[1:-1]], axis=1)
    return np.vstack([top, bottom, left, right])


def _colour_gain(
    aam: AAM, image: np.ndarray, points: np.ndarray, params: AAMParams, band: float = 0.06
) -> np.ndarray:
    """Per-channel least-squares gain from the reconstruction to the real face near the border.

    ``band`` is the width of the border band as a fraction of the frame's width. The AAM
    reconstruction is smoother (and often a little darker) than the real face; matching it where
    the two meet hides the seam. The gain is limited to [0.8, 1.25].
    """
    c = aam.channels
    real = aam.sample(image, points).reshape(-1, c).astype(np.float64)
    recon = aam.appearance_model.instance(params.lam).reshape(-1, c).astype(np.float64)
    inside = aam.frame.mask.astype(np.uint8)
    dist = cv2.distanceTransform(inside, cv2.DIST_L2, 3)
    px = aam.frame.pixels
    near = dist[px[:, 1], px[:, 0]] <= max(2.0, band * aam.frame.shape[1])
    num = (real[near] * recon[near]).sum(axis=0)
    den = (recon[near] ** 2).sum(axis=0)
    gain = np.where(den > 0, num / np.maximum(den, 1e-12), 1.0)
    return np.clip(gain, 0.8, 1.25)


#: Blur (reference-frame pixels) of the appearance change added to real pixels: it carries
#: shading and creases, not the PCA's soft copies of eyelashes and glasses rims.
DETAIL_SIGMA = 1.0
#: The appearance detail uses at most this many of the first (largest) modes.
DETAIL_MODES = 64
#: The appearance detail is resampled as uint8 about this value (changes of +-127 grey levels).
DETAIL_ZERO = 128


#: Around each eye (its six points' polygon grown this many times across and up and down about
#: its centre, on the model frame, feathered) the appearance change fades out as the clone's eye
#: opens: all of it at or under EYE_DETAIL_FADE[0] of the portrait's eye opening, none from
#: EYE_DETAIL_FADE[1] on. The change between two people's appearance bases carries the driver's
#: eyes (lp_d6's white, made-up eyes opened wide drew pale ghost lids and darker irises over the
#: London photos' own eyes); where the clone's eye is about as open as the target's own, the
#: target's eye is right as it is, moved by the warp. A closing eye still takes the change: it
#: draws the closed lid a photo does not have. Not for one person's own appearance
#: (self-reenactment, median gap closed 0.69 -> 0.66 with it). lp_d18, lp_d6 and lp_d3 onto 8
#: London photos, pairs meeting each goal before -> after: mouth amplitude 11 -> 12, mouth
#: shape 7 -> 8, eye opening amplitude 15 -> 13 (median 0.75 -> 0.72), the rest unchanged;
#: lp_d6 and cap13_edit2 onto 8 clips: mouth and eye amplitude 13 -> 12 each, the rest
#: unchanged.
EYE_DETAIL_GROWTH = (1.8, 4.0)
EYE_DETAIL_FADE = (0.6, 0.9)
#: EYE_DETAIL_GROWTH for a one-photo target, whose detail is the driver's own modes': grown
#: across over the driver's make-up beside the eyes. lp_d6's winged eyeliner, moving over her
#: mesh as her eyes open wide, drew dark wings above the outer corners of London 126_03's eyes
#: (changes of -50 grey levels there) at 1.8; none at 2.6.
PHOTO_EYE_DETAIL_GROWTH = (2.6, 4.0)
#: A one-photo target's detail fades in from the mesh's outline over this many inter-ocular
#: distances (smoothstep): there the driver's modes carry her hair and background moving in and
#: out of her mesh as her head turns (lp_d6's dark hair at her temples drew dark marks on the
#: temples of London 126_03 and 137_03 on her turns), not a change of the face.
PHOTO_DETAIL_OUTLINE = 0.3
#: ... and away from its eyes and mouth (each outline grown the second and third of these
#: times about its centre, feathered) its detail loses its broad part (a blur of the first,
#: IODs): the driver's modes carry her light as much as her face, and lp_d3's sneer, her cheek
#: lifted into her lamp, drew a pale patch on London 135_03's cheek; the creases stay. Taken
#: everywhere, the shading of a mouth opening and a lid closing went too (90 photo pairs,
#: eyes grown 1.3 and the mouth 1.2: mouth amplitude 76 -> 71 pairs in the goal, every goal
#: 32 -> 28; as here, and with the driving mouth's inside held warm, see render._texture's
#: WHITES_OVER_LIPS: 75 and 30).
PHOTO_DETAIL_SHADING = (0.08, 1.6, 1.8)


@njit(cache=True, nogil=True)
def _fade_towards_zero(flat, idx, weight, fade):
    """``flat[idx]`` (uint8 about DETAIL_ZERO) moved towards DETAIL_ZERO by ``fade * weight``
    (rounded; a convex mix of uint8 values stays within 0..255)."""
    for i in range(idx.shape[0]):
        kept = 1.0 - fade * weight[i]
        row = flat[idx[i]]
        for c in range(row.shape[0]):
            row[c] = np.uint8(DETAIL_ZERO + (np.float64(row[c]) - DETAIL_ZERO) * kept + 0.5)


def _borrows_modes(aam: AAM) -> bool:
    """Whether ``aam`` (a one-photo target's model) has no appearance modes of its own: its
    detail is drawn from the driver's."""
    return aam.appearance_model.n_params == 0


def _faded_at_outline(components: np.ndarray, frame: ReferenceFrame, channels: int
                      ) -> np.ndarray:
    """Detail ``components`` (k, P * channels, laid out on ``frame``) faded in from the mesh's
    outline over PHOTO_DETAIL_OUTLINE inter-ocular distances (a smoothstep of the distance)."""
    k = len(components)
    if k == 0:
        return components
    inside = np.pad(frame.mask.astype(np.uint8), 1)  # the frame's edge counts as outside
    dist = cv2.distanceTransform(inside, cv2.DIST_L2, 5)[1:-1, 1:-1]
    t = np.clip(dist / (PHOTO_DETAIL_OUTLINE * interocular_distance(frame.points)), 0.0, 1.0)
    fade = (t * t * (3.0 - 2.0 * t)).astype(np.float32).reshape(1, -1, 1)
    return (components.reshape(k, -1, channels) * fade).reshape(k, -1).astype(components.dtype)


def _without_shading(components: np.ndarray, frame: ReferenceFrame, channels: int
                     ) -> np.ndarray:
    """Detail ``components`` (k, P * channels, laid out on ``frame``) less their broad part
    (their blur within the mesh, normalised, over PHOTO_DETAIL_SHADING's inter-ocular
    distances), but about the eyes and the mouth (68 points; see PHOTO_DETAIL_SHADING)."""
    k = len(components)
    sigma_iod, eye_growth, mouth_growth = PHOTO_DETAIL_SHADING
    if k == 0 or sigma_iod <= 0:
        return components
    h, w = frame.shape
    fp = frame.points
    iod = float(interocular_distance(fp))
    mask = frame.mask.astype(np.float32)
    sigma = sigma_iod * iod
    norm = cv2.GaussianBlur(mask, (0, 0), sigma)
    norm = np.where(norm > 1e-3, norm, 1.0)[:, :, None]
    kept = np.zeros((h, w), np.float32)  # where the broad part stays
    if is_ibug68(len(fp)):
        for region, growth in (("right_eye", eye_growth), ("left_eye", eye_growth),
                               ("outer_lips", mouth_growth)):
            q = fp[IBUG68_REGIONS[region]]
            centre = q.mean(axis=0)
            hull = cv2.convexHull((centre + (q - centre) * growth).astype(np.float32))
            cv2.fillConvexPoly(kept, hull.astype(np.int32), 1.0)
        kept = cv2.GaussianBlur(kept, (0, 0), 0.05 * iod)
    taken = ((1.0 - kept) * mask)[:, :, None]
    out = np.empty_like(components)
    for i, comp in enumerate(components):
        image = comp.reshape(h, w, channels)
        broad = cv2.GaussianBlur(image * mask[:, :, None], (0, 0), sigma)
        out[i] = (image - taken * broad.reshape(h, w, channels) / norm).ravel()
    return out


def _eye_detail(aam: AAM, p: np.ndarray, enabled: bool) -> dict:
    """The scene's ``_eye_detail`` (per eye: flat pixel indices of the model frame and their
    weights) and ``_eye_open`` (the portrait's eye openings, its shape parameters ``p``)."""
    if not enabled or not is_ibug68(aam.n_points):
        return {"_eye_detail": None, "_eye_open": None}
    frame = aam.frame
    fp = frame.points
    iod = float(interocular_distance(fp))
    growth = PHOTO_EYE_DETAIL_GROWTH if _borrows_modes(aam) else EYE_DETAIL_GROWTH
    masks = []
    for eye in ("right_eye", "left_eye"):  # eye_openings' order
        q = fp[IBUG68_REGIONS[eye]]
        centre = q.mean(axis=0)
        mask = np.zeros(frame.shape, np.float32)
        grown = centre + (q - centre) * growth
        cv2.fillConvexPoly(mask, cv2.convexHull(grown.astype(np.float32)).astype(np.int32), 1.0)
        mask = cv2.GaussianBlur(mask, (0, 0), 0.05 * iod).ravel()
        keep = np.flatnonzero(mask > 0.01)
        masks.append((keep, mask[keep].astype(np.float32)))
    shape = aam.shape_model.instance(p)
    return {"_eye_detail": tuple(masks), "_eye_open": np.asarray(eye_openings(shape))}


def _detail(components: np.ndarray | None) -> dict:
    """The scene's ``_detail_components`` (int16) and ``_detail_scale`` for float ones."""
    if components is None:
        return {"_detail_components": None, "_detail_scale": None}
    peak = np.abs(components).max(axis=1)
    scale = np.where(peak > 0, peak / 32767.0, 1.0).astype(np.float32)
    q = np.round(components / scale[:, None]).astype(np.int16)
    return {"_detail_components": q, "_detail_scale": scale}


def _in_own_colour(components: np.ndarray, face: np.ndarray) -> np.ndarray:
    """RGB detail ``components`` (k, P * 3) as the change of their grey (the mean of the
    channels) in the colour of ``face`` (its pixels, (..., 3) flat): each channel in the
    proportion of the face's mean colour.

    A one-photo target borrows the driver's appearance modes: its detail is the driver's
    change in the driver's colours, laid on another person's skin. On a dark-skinned face
    (London 137_03) lp_d6's changes round her mouth and cheeks (red lips and skin against a
    white wall) drew an ashy blue-grey ring round the mouth and a lavender tongue; on lighter
    skin, grey-green smudges on her turned, blurred frames. In the photo's own colour the
    shading and creases stay and the driver's hues go. 3 drivers onto 10 London photos, pairs
    meeting each goal before -> after: mouth shape 11 -> 13, mouth r 24 -> 23, eye amplitude
    20 -> 19, brows 28 -> 27, sharpness 22 -> 21, the rest alike (every goal 5 -> 4); without
    any detail brows fell 28 -> 25 (median r 0.83 -> 0.71) and sharpness 22 -> 19.
    """
    colour = np.asarray(face, dtype=np.float64).reshape(-1, 3).mean(axis=0)
    tint = (colour / max(float(colour.mean()), 1.0)).astype(np.float32)
    k = len(components)
    if k == 0:
        return components
    grey = components.reshape(k, -1, 3).mean(axis=2, keepdims=True)
    return (grey * tint).reshape(k, -1).astype(components.dtype)


def _low_pass(frame: ReferenceFrame, components: np.ndarray, channels: int) -> np.ndarray:
    """Components laid out on ``frame`` (flat), blurred within the mesh (normalised)."""
    h, w = frame.shape
    mask = frame.mask.astype(np.float32)
    norm = cv2.GaussianBlur(mask, (0, 0), DETAIL_SIGMA)
    norm = np.where(norm > 1e-3, norm, 1.0)[:, :, None]
    out = np.empty_like(components)
    for i, comp in enumerate(components):
        img = comp.reshape(h, w, channels) * mask[:, :, None]
        blurred = cv2.GaussianBlur(img, (0, 0), DETAIL_SIGMA).reshape(h, w, channels)
        out[i] = (blurred / norm * mask[:, :, None]).ravel()
    return out


def _project(model: AppearanceModel, aam: AAM, image: np.ndarray, points: np.ndarray
             ) -> np.ndarray:
    """Parameters (l,) float32 of ``image`` (face at ``points``) in the appearance basis."""
    return np.asarray(model.project(aam.sample(image, points)), dtype=np.float32)


def _appearance_images(
    aam: AAM, model: AppearanceModel, gain: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and components laid out on the model's frame (flat), with the colour gain folded in.

    ``ReferenceFrame.to_image`` is linear (outside 0, border band copies), so the image of
    ``A0 + A lam`` is ``image(A0) + sum lam_i image(A_i)``: one matrix-vector product a frame.
    """
    frame, c = aam.frame, aam.channels
    if model.mean.size != frame.n_pixels * c:
        raise ValueError(
            f"appearance vectors have {model.mean.size} values; the target's frame needs "
            f"{frame.n_pixels * c}"
        )
    g = np.asarray(gain, dtype=np.float32)
    mean = (frame.to_image(model.mean, c) * g).ravel()
    comps = np.empty((model.n_params, mean.size), dtype=np.float32)
    for i, comp in enumerate(model.components):
        comps[i] = (frame.to_image(comp, c) * g).ravel()
    return mean, comps
