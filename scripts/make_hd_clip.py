"""Make an HD test clip from a shared clip: small face in a large frame, optionally head-turned.

No clip in ``../shared/data`` is HD, so tests and benchmarks make their own (not committed)::

    python scripts/make_hd_clip.py ../shared/data/videos/lp_d3.mp4 hd.mp4 [--size 1920x1080]
        [--height 0.333] [--yaw 20] [--frames N] [--x 0.62]

Each frame of the source clip is scaled to ``height`` of the output frame's height and placed at
horizontal position ``x`` (a fraction of the width); the rest of the frame continues the clip's
own edge pixels (its wall sideways and above, the person's clothes down to the bottom edge), with
a few shelf-like straight lines on the wall away from the person and a black padding strip
along the left edge (straight edges that must stay straight when the head moves). ``--yaw`` turns
the head by warping: a homography that maps the clip as if it were a card rotated about its
vertical axis by that many degrees (the face side nearer the camera gets wider), seen by a
camera with a 50 degree field of view -- a stand-in for a real head turn.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np


def yaw_homography(w: int, h: int, degrees: float, fov: float = 50.0) -> np.ndarray:
    """Homography (3, 3) taking a ``w`` x ``h`` image to its view when rotated about the
    vertical axis through its centre by ``degrees``."""
    f = 0.5 * w / math.tan(math.radians(fov) / 2)
    a = math.radians(degrees)
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64)
    x = corners[:, 0] - (w - 1) / 2
    y = corners[:, 1] - (h - 1) / 2
    # Rotate the card (x, y, 0) about the y axis, then project from distance f.
    xr, zr = x * math.cos(a), x * math.sin(a) + f
    proj = np.stack([f * xr / zr + (w - 1) / 2, f * y / zr + (h - 1) / 2], axis=1)
    return cv2.getPerspectiveTransform(corners.astype(np.float32), proj.astype(np.float32))


def hd_frame(image: np.ndarray, size: tuple[int, int], height: float, x: float, yaw: float,
             pad: int) -> np.ndarray:
    """One HD frame (RGB uint8, ``size`` = (width, height)) around ``image``."""
    out_w, out_h = size
    h, w = image.shape[:2]
    if yaw:
        image = cv2.warpPerspective(image, yaw_homography(w, h, yaw), (w, h),
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    s = height * out_h / h
    small = cv2.resize(image, (int(round(w * s)), int(round(h * s))), interpolation=cv2.INTER_AREA)
    sh, sw = small.shape[:2]
    if sh > out_h or sw > out_w - pad:
        raise ValueError(f"the clip scaled to {sw}x{sh} does not fit a {out_w}x{out_h} frame "
                         f"beside its {pad}-pixel padding strip; give a smaller --height")
    x0 = min(max(int(round(x * out_w - sw / 2)), pad), out_w - sw)
    y0 = min(max(int(round(0.4 * out_h - sh / 2)), 0), out_h - sh)
    out = cv2.copyMakeBorder(small, y0, out_h - sh - y0, x0, out_w - sw - x0,
                             cv2.BORDER_REPLICATE)
    dark = tuple(int(v) for v in np.median(small[:4].reshape(-1, 3), axis=0) * 0.55)
    for yf in (0.12, 0.3, 0.55):  # shelves on the wall, clear of the person
        y = int(yf * out_h)
        cv2.rectangle(out, (pad, y), (max(pad, x0 - int(0.15 * out_w)), y + 5), dark, -1)
        cv2.rectangle(out, (min(out_w - 1, x0 + sw + int(0.15 * out_w)), y), (out_w - 1, y + 5),
                      dark, -1)
    out[:, :pad] = 0
    return out


def make_hd_clip(src: str | Path, dst: str | Path, size: tuple[int, int] = (1920, 1080),
                 height: float = 1 / 3, x: float = 0.62, yaw: float = 0.0,
                 frames: int | None = None, pad: int | None = None) -> Path:
    """Write the HD version of ``src`` to ``dst`` (H.264); returns ``dst``."""
    from aamclone.video import VideoWriter, open_frames

    pad = int(round(0.03 * size[0])) if pad is None else int(pad)
    with open_frames(src) as reader, VideoWriter(dst, reader.fps, size, crf=20,
                                                 preset="ultrafast") as out:
        for k, frame in enumerate(reader):
            if frames is not None and k >= frames:
                break
            out.write(hd_frame(frame.image, size, height, x, yaw, pad))
    return Path(dst)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--size", default="1920x1080")
    ap.add_argument("--height", type=float, default=1 / 3)
    ap.add_argument("--x", type=float, default=0.62)
    ap.add_argument("--yaw", type=float, default=0.0)
    ap.add_argument("--frames", type=int)
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))
    try:
        out = make_hd_clip(args.src, args.dst, (w, h), args.height, args.x, args.yaw,
                           args.frames)
    except ValueError as e:
        print(f"{args.src}: {e}", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
