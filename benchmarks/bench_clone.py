"""Per-frame cost of expression cloning: parameter mapping and compositing into a 512x512 frame.

Run ``python benchmarks/bench_clone.py``. Models are built from real frames of
``../shared/data/videos`` (source lp_d18, targets lp_d10 and lp_d3, both 512x512) with dlib
landmarks. Every row is the median over many frames; baselines run in the same process:

* mapping: the *naive* mapping without precomputed matrices -- rebuild the source's full shape
  and appearance displacement vectors and project them onto the target's bases every frame;
* compositing: the same rendered face pasted with ``cv2.seamlessClone`` (Poisson blending), and
  the face rendered by a naive per-triangle ``cv2.warpAffine`` renderer.

Goals: mapping < 20 us per frame per target; render + composite < 3 ms per 512x512 frame.
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np

from _common import clip_frames, median_ms
from aamclone.clone import Mapping
from aamclone.landmarks import DlibLandmarker, ibug68_reference
from aamclone.model import apply_transform, build_aam
from aamclone.render import TargetScene

VIDEOS = Path(__file__).resolve().parents[2] / "shared" / "data" / "videos"


def median_time(fn, n: int, warmup: int = 3) -> float:
    """Median seconds of ``fn()`` over ``n`` calls (timed one by one)."""
    return median_ms(fn, repeat=n, warmup=warmup) / 1e3


def median_time_batched(fn, n: int, batch: int = 200) -> float:
    """Median per-call seconds over ``n`` batches of ``batch`` calls (for microsecond calls)."""
    fn()
    times = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        for _ in range(batch):
            fn()
        times[i] = (time.perf_counter() - t) / batch
    return float(np.median(times))


def naive_map(source, target, p, lam, k=3.0):
    """Mapping without precomputation: full displacement vectors projected every frame."""
    d = p @ source.shape_model.components  # (2n,) the source's displacement
    q = target.shape_model.clamp(target.shape_model.components @ d, k)
    shape = target.shape_model.instance(q)
    a = lam.astype(np.float32) @ source.appearance_model.components  # (N * C,)
    lam_t = target.appearance_model.clamp(target.appearance_model.components @ a, k)
    return shape, lam_t


def naive_triangle_render(aam, lam, points, out):
    """Reference renderer: one cv2.warpAffine per triangle (what a first implementation does)."""
    app = aam.appearance_image(lam)
    src_pts = aam.frame.points
    for tri in aam.frame.triangles:
        s = src_pts[tri].astype(np.float32)
        d = points[tri].astype(np.float32)
        x, y, w, h = cv2.boundingRect(d)
        if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > out.shape[1] or y + h > out.shape[0]:
            continue
        m = cv2.getAffineTransform(s, (d - [x, y]).astype(np.float32))
        patch = cv2.warpAffine(app, m, (w, h), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT_101)
        mask = np.zeros((h, w), np.uint8)
        cv2.fillConvexPoly(mask, np.round(d - [x, y]).astype(np.int32), 1)
        roi = out[y:y + h, x:x + w]
        roi[mask > 0] = np.clip(patch[mask > 0] + 0.5, 0, 255).astype(np.uint8)
    return out


def main() -> int:
    if not VIDEOS.is_dir():
        print(f"no data at {VIDEOS}", file=sys.stderr)
        return 1
    lm = DlibLandmarker()

    def model(frames, frame=None):
        pts = [lm(f).points for f in frames]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            kw = {"frame": frame} if frame is not None else {
                "triangles": ibug68_reference()["triangles"]}
            return build_aam(frames, pts, scheme="ibug68", **kw), pts

    t0 = time.perf_counter()
    src_frames = clip_frames("lp_d18", np.linspace(0, 215, 14).round())
    source, src_pts = model(src_frames)
    targets = {}
    for name, n in (("lp_d10", 448), ("lp_d3", 354)):
        frames = clip_frames(name, np.linspace(0, n - 1, 14).round())
        targets[name] = (frames, *model(frames, source.frame))
    print(f"models built in {time.perf_counter() - t0:.1f} s; shape/appearance params: source "
          f"{source.shape_model.n_params}/{source.appearance_model.n_params}, "
          + ", ".join(f"{k} {v[1].shape_model.n_params}/{v[1].appearance_model.n_params}"
                      for k, v in targets.items())
          + f"; frame {source.frame.n_pixels} px")
    drive = [source.project(f, p) for f, p in zip(src_frames, src_pts, strict=True)]

    rows: list[tuple[str, float, str]] = []

    # -- mapping ------------------------------------------------------------------------------
    i = 0

    def next_params():
        nonlocal i
        i = (i + 1) % len(drive)
        return drive[i]

    for name, (_, target, _) in targets.items():
        base = None
        for method, kw in (("map", {}), ("map-residual", {}), ("map-residual", {"ellipsoid": True}),
                           ("substitute", {})):
            m = Mapping.between(source, target, method, **kw)
            t = median_time_batched(lambda m=m: m.apply(*_pl(next_params())), 30)
            label = f"map to {name}: {method}" + (" (ellipsoid)" if kw else "")
            rows.append((label, t, "goal < 20 us"))
            base = base or t
        t_naive = median_time_batched(lambda target=target: naive_map(
            source, target, *_pl(next_params())), 10, 20)
        rows.append((f"map to {name}: naive baseline (no precomputed R)", t_naive,
                     f"x{t_naive / base:.0f} the precomputed map"))

    # -- compositing --------------------------------------------------------------------------
    for name, (frames, target, pts) in targets.items():
        rows += bench_composite(name, source, target, frames[0], pts[0], drive)

    load = os.getloadavg()
    print(f"\nmedian per-frame times (load average {load[0]:.2f} on {os.cpu_count()} CPUs)\n")
    width = max(len(r[0]) for r in rows)
    print(f"{'what':<{width}}  {'time':>10}  note")
    for label, t, note in rows:
        value = f"{t * 1e6:8.1f} us" if t < 1e-3 else f"{t * 1e3:8.2f} ms"
        print(f"{label:<{width}}  {value:>10}  {note}")
    return 0


def bench_composite(name, source, target, image, points, drive) -> list[tuple[str, float, str]]:
    """Rows for compositing mapped faces into one target frame, with the baselines."""
    rows = []
    scene = TargetScene.from_image(target, image, points)
    exact = TargetScene.from_image(target, image, points, warp_step=1)
    mapping = Mapping.between(source, target, "map-residual")
    mapped = [mapping.apply(d.p, d.lam) for d in drive]
    out = np.empty_like(scene.image)
    counter = iter(range(10**9))

    def next_mapped():
        return mapped[next(counter) % len(mapped)]

    def next_params():
        d = drive[next(counter) % len(drive)]
        return d.p, d.lam

    t_fast = median_time(lambda: scene.render(*next_mapped(), out=out), 200)
    rows.append((f"composite into {name} {scene.size[1]}x{scene.size[0]}", t_fast,
                 "goal < 3 ms"))
    t_exact = median_time(lambda: exact.render(*next_mapped(), out=out), 60)
    rows.append(("  same, exact full-res background warp", t_exact, f"x{t_exact / t_fast:.1f}"))
    t_e2e = median_time(lambda: scene.render(*mapping.apply(*next_params()), out=out), 200)
    rows.append(("  map + composite (one target)", t_e2e, ""))

    # Baselines: the face rendered alone (AAM.render), then Poisson-blended.
    face = np.zeros_like(scene.image)

    def render_face():
        shape, lam = next_mapped()
        face[...] = 0
        return target.render(_params(scene, shape, lam), face)

    t_face = median_time(render_face, 100)
    rows.append(("  baseline parts: AAM.render face only", t_face, ""))
    cov = render_face()
    x, y, w, h = cv2.boundingRect((cov > 0).astype(np.uint8))
    centre = (x + w // 2, y + h // 2)
    mask = cv2.erode((cov > 0).astype(np.uint8) * 255, np.ones((3, 3), np.uint8))

    def seamless():
        render_face()
        return cv2.seamlessClone(face, scene.image, mask, centre, cv2.NORMAL_CLONE)

    t_seam = median_time(seamless, 15)
    rows.append(("  baseline: AAM.render + cv2.seamlessClone", t_seam,
                 f"x{t_seam / t_fast:.1f} the composite"))

    def naive():
        shape, lam = next_mapped()
        return naive_triangle_render(target, lam, apply_transform(scene.pose, shape),
                                     scene.image.copy())

    t_naive = median_time(naive, 15)
    rows.append(("  baseline: per-triangle cv2.warpAffine face render (no blend)", t_naive,
                 f"x{t_naive / t_fast:.1f} the composite"))
    return rows


def _pl(params):
    return params.p, params.lam


def _params(scene, shape, lam):
    from aamclone.model import AAMParams

    p = scene.aam.shape_model.project(shape)
    return AAMParams(scene.pose, p, lam)


if __name__ == "__main__":
    sys.exit(main())
