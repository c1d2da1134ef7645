"""Pictures of models and training sets: the model sheet (the paper's Figure 1), contact sheets."""

from __future__ import annotations

import cv2
import numpy as np

from ..model import AAM

_WHITE = (255, 255, 255)
_TEXT = (30, 30, 30)


def draw_mesh(
    image: np.ndarray,
    points: np.ndarray,
    triangles: np.ndarray,
    color: tuple[int, int, int] = (0, 200, 0),
    point_color: tuple[int, int, int] | None = (255, 40, 40),
    thickness: int = 1,
) -> np.ndarray:
    """Draw a triangle mesh (and its vertices) onto an RGB uint8 ``image`` in place."""
    shift = 4  # sub-pixel drawing: coordinates in 1/16 pixel
    pts = np.round(np.asarray(points) * (1 << shift)).astype(np.int32)
    polys = [pts[t].reshape(-1, 1, 2) for t in triangles]
    cv2.polylines(image, polys, True, color, thickness, cv2.LINE_AA, shift)
    if point_color is not None:
        for x, y in pts:
            cv2.circle(image, (int(x), int(y)), 2 << shift, point_color, -1, cv2.LINE_AA, shift)
    return image


def label_tile(tile: np.ndarray, text: str) -> np.ndarray:
    """``tile`` (RGB) with a caption bar above it."""
    bar = np.full((18, tile.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _TEXT, 1, cv2.LINE_AA)
    return np.concatenate([bar, tile], axis=0)


def _pad_to(tile: np.ndarray, h: int, w: int) -> np.ndarray:
    out = np.full((h, w, 3), 255, np.uint8)
    y, x = (h - tile.shape[0]) // 2, (w - tile.shape[1]) // 2
    out[y : y + tile.shape[0], x : x + tile.shape[1]] = tile
    return out


def grid(tiles: list[list[np.ndarray]], gap: int = 6) -> np.ndarray:
    """Lay out rows of RGB tiles on white, each cell padded to the largest tile."""
    h = max(t.shape[0] for row in tiles for t in row)
    w = max(t.shape[1] for row in tiles for t in row)
    ncol = max(len(row) for row in tiles)
    sheet = np.full((len(tiles) * (h + gap) + gap, ncol * (w + gap) + gap, 3), 255, np.uint8)
    for r, row in enumerate(tiles):
        for c, t in enumerate(row):
            y, x = gap + r * (h + gap), gap + c * (w + gap)
            sheet[y : y + h, x : x + w] = _pad_to(t, h, w)
    return sheet


def _rgb(face: np.ndarray, mask: np.ndarray) -> np.ndarray:
    face = face if face.shape[2] == 3 else np.repeat(face, 3, axis=2)
    out = np.full(face.shape, 255, np.uint8)
    out[mask] = face[mask]
    return out


def model_sheet(model: AAM, n_modes: int = 3, k: float = 3.0, zoom: float = 2.0) -> np.ndarray:
    """The model at a glance, as in the paper's Figure 1.

    First row: the base mesh and the base appearance. Then one row per shape mode (rendered with
    the base appearance) at ``-k σ``, base, ``+k σ``, and one row per appearance mode (on the
    base shape) likewise.

    Returns
    -------
    (H, W, 3) uint8 RGB
    """
    sm, am = model.shape_model, model.appearance_model

    def face(p=None, lam=None) -> np.ndarray:
        img, mask = model.instance(p, lam)
        img = _rgb(img, mask)
        return cv2.resize(img, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_LINEAR)

    base = face()
    mesh = np.full_like(base, 255)
    lo = np.floor(sm.mean.min(axis=0)) - 4
    draw_mesh(mesh, (sm.mean - lo) * zoom, model.frame.triangles)
    rows = [[label_tile(mesh, "base shape s0"), label_tile(base, "base appearance A0")]]
    for kind, n_params, eig in (
        ("shape", sm.n_params, sm.eigenvalues),
        ("appearance", am.n_params, am.eigenvalues),
    ):
        for i in range(min(n_modes, n_params)):
            row = []
            for sign in (-1, 0, 1):
                v = np.zeros(n_params)
                v[i] = sign * k * np.sqrt(eig[i])
                base_tag = "s0" if kind == "shape" else "A0"
                tag = base_tag if sign == 0 else f"{'+' if sign > 0 else '-'}{k:g} sd"
                img = face(p=v) if kind == "shape" else face(lam=v)
                row.append(label_tile(img, f"{kind} mode {i + 1}: {tag}"))
            rows.append(row)
    sheet = grid(rows)
    title = np.full((26, sheet.shape[1], 3), 255, np.uint8)
    text = (
        f"{model.scheme}: {sm.n_points} points, {sm.n_params} shape modes, "
        f"{am.n_params} appearance modes, {model.frame.n_pixels} pixels x {model.channels} ch"
    )
    cv2.putText(title, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _TEXT, 1, cv2.LINE_AA)
    return np.concatenate([title, sheet], axis=0)


def contact_sheet(
    images: list[np.ndarray],
    points: list[np.ndarray],
    triangles: np.ndarray | None = None,
    labels: list[str] | None = None,
    tile: int = 200,
) -> np.ndarray:
    """Thumbnails of images with their landmarks (and mesh), in a grid of about 5 columns."""
    tiles = []
    for i, (img, pts) in enumerate(zip(images, points, strict=True)):
        img = img if img.ndim == 3 else np.repeat(img[:, :, None], 3, axis=2)
        # Crop around the face (1.6x its box) so the landmarks are visible.
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c, half = (lo + hi) / 2, 0.8 * (hi - lo).max()
        x0, y0 = np.maximum(np.floor(c - half), 0).astype(int)
        x1 = int(min(np.ceil(c[0] + half), img.shape[1]))
        y1 = int(min(np.ceil(c[1] + half), img.shape[0]))
        crop = np.ascontiguousarray(img[y0:y1, x0:x1])
        s = tile / max(crop.shape[:2])
        crop = cv2.resize(crop, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        local = (pts - (x0, y0)) * s
        if triangles is not None:
            draw_mesh(crop, local, triangles, color=(0, 220, 0), point_color=(255, 60, 60))
        else:
            for x, y in local:
                cv2.circle(crop, (int(round(x)), int(round(y))), 2, (255, 60, 60), -1)
        tiles.append(label_tile(crop, labels[i] if labels else str(i)))
    ncol = 5
    return grid([tiles[i : i + ncol] for i in range(0, len(tiles), ncol)])
