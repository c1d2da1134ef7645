"""How much of self-reenactment's gap a renderer drawing from the target's own frames can close.

Run: ``python scripts/reenact_ceiling.py CLIP [CLIP ...] [--split 0.5]``.

``aamclone reenact`` builds a model from the first half of a clip and compares its clones of the
second half with the real frames (SSIM in the face after similarity alignment), beside a still
photo (the clip's first frame) and the next real frame. This script measures what any clone
drawn from the first half's real pixels could reach, with two oracles: the real frame's own
landmarks as the shape (no tracking or mapping error), and, of the model's exemplars (its real
training frames), the one that turns out nearest the truth. For every third frame of the second
half (at most 300 frames) it warps, piecewise affinely onto the real landmarks:

- the portrait (the base every clone is drawn from);
- each exemplar, keeping the best.

It prints the mean SSIM of each beside the still photo and the next real frame, and the share of
the still-to-next gap each closes. Where the best exemplar closes less than the goal (0.5), no
rendering of the first half's frames can meet it on that clip: the second half differs from the
first in fine detail (skin, glasses, hair), not only in expression and light.

Convention: points ``(n, 2)`` float ``(x, y)`` pixels, y down.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np

from aamclone.evaluate import align_face, face_mask, face_ssim
from aamclone.landmarks import get_landmarker
from aamclone.training import build_from_media
from aamclone.video import open_frames, read_frames
from aamclone.warp import FineImage, rasterise, sample_mesh


def grey(image):
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)


def warp_onto(image, src_points, dst_points, triangles, under):
    """``image``'s mesh (vertices ``src_points``) drawn at ``dst_points`` over a copy of
    ``under`` (same size as ``under``), resampled as the clone renderer does (bilinear, from a
    3x Lanczos copy)."""
    fine = FineImage.of(image, 3, src_points)
    h, w = under.shape[:2]
    tri = rasterise(dst_points, triangles, 0, 0, np.empty((h, w), np.int32))
    out = np.zeros_like(under)
    sample_mesh(fine.image, fine.points(src_points), dst_points, triangles, tri, 0, 0, out,
                np.zeros((len(triangles), 2, 3)), np.zeros((h, w), np.float32),
                np.zeros((h, w), np.float32))
    out[tri < 0] = under[tri < 0]
    return out


def ceiling(video: Path, split: float, every: int = 3, max_frames: int = 300) -> dict:
    with open_frames(video) as frames:
        n = frames.count()
    cut = int(round(n * split))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, _, _ = build_from_media(video, frame_range=(0, cut))
    triangles = np.ascontiguousarray(model.frame.triangles, dtype=np.int32)
    find = get_landmarker("dlib")

    def points(image):
        found = find(image)
        return None if found is None else found.points

    idx = list(range(cut, min(n, cut + max_frames) - 1, every))
    wanted = sorted({0, *idx, *(i + 1 for i in idx)})
    images = {f.index: f.image for f in read_frames(video, wanted)}
    still, still_pts = images[0], points(images[0])
    portrait, portrait_pts = model.portrait
    ex = model.exemplars
    rows = []
    for i in idx:
        real_pts, next_pts = points(images[i]), points(images[i + 1])
        if real_pts is None or next_pts is None or still_pts is None:
            continue
        size = images[i].shape[:2]
        mask = face_mask(real_pts, size)
        real_grey = grey(images[i])

        def score(image, _real=real_grey, _mask=mask):
            return face_ssim(grey(image), _real, _mask)

        base = align_face(portrait, portrait_pts, real_pts, size)
        best = max(score(warp_onto(ex.images[k], ex.points[k], real_pts, triangles, base))
                   for k in range(len(ex)))
        rows.append([score(align_face(still, still_pts, real_pts, size)),
                     score(warp_onto(portrait, portrait_pts, real_pts, triangles, base)), best,
                     score(align_face(images[i + 1], next_pts, real_pts, size))])
    if not rows:
        raise SystemExit(f"{video}: no frame with a face in both it and the next")
    still_s, portrait_s, best_s, next_s = np.mean(rows, axis=0)
    gap = next_s - still_s
    return {"clip": video.stem, "frames": len(rows), "still": still_s, "portrait": portrait_s,
            "best": best_s, "next": next_s,
            "portrait_gap": (portrait_s - still_s) / gap if gap > 0 else float("nan"),
            "best_gap": (best_s - still_s) / gap if gap > 0 else float("nan")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("clips", nargs="+", type=Path)
    ap.add_argument("--split", type=float, default=0.5)
    args = ap.parse_args()
    print(f"{'clip':14} {'frames':>6} {'still':>6} {'portrait':>8} {'best ex.':>8} {'next':>6} "
          f"{'gap: portrait':>13} {'best ex.':>8}")
    for clip in args.clips:
        if not clip.is_file():
            print(f"{clip}: no such file", file=sys.stderr)
            return 1
        r = ceiling(clip, args.split)
        print(f"{r['clip']:14} {r['frames']:6d} {r['still']:6.3f} {r['portrait']:8.3f} "
              f"{r['best']:8.3f} {r['next']:6.3f} {r['portrait_gap']:13.2f} {r['best_gap']:8.2f}",
              flush=True)
    print("portrait / best ex.: the portrait / the exemplar nearest the truth, warped onto the "
          "real frame's own landmarks (two oracles); gap: share of still-to-next closed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
