"""The menpofit side of ``bench_fit.py``: run in its own venv (menpofit 0.7.1, numpy<2).

Usage: ``python menpo_fit.py IN.npz OUT.json``. ``IN.npz`` holds, for each case ``k``:
``train_images_k`` (t, H, W) uint8 grey, ``train_shapes_k`` (t, n, 2), ``test_image_k`` (H, W),
``test_truth_k`` (n, 2), ``inits_k`` (r, n, 2), plus ``n_cases``, ``n_shape``, ``n_appearance``,
``diagonal``, ``max_iters``. Points are (x, y), pixel centres on integers (menpo's own convention,
with the axes swapped). Writes the per-fit times (ms) and mean point errors (px) of menpofit's
LucasKanadeAAMFitter with project-out IC and alternating IC on a HolisticAAM of the same data.
"""

from __future__ import annotations

import json
import sys
import time
import warnings

import numpy as np

warnings.filterwarnings("ignore")

import menpo.io  # noqa: E402,F401
from menpo.image import Image  # noqa: E402
from menpo.shape import PointCloud  # noqa: E402
from menpofit.aam import (  # noqa: E402
    AlternatingInverseCompositional,
    HolisticAAM,
    LucasKanadeAAMFitter,
    ProjectOutInverseCompositional,
    WibergInverseCompositional,
)


def to_image(grey: np.ndarray, points: np.ndarray | None = None) -> Image:
    img = Image(grey.astype(np.float64)[None] / 255.0, copy=False)
    if points is not None:
        img.landmarks["PTS"] = PointCloud(points[:, ::-1].copy())
    return img


def main(inp: str, out: str) -> None:
    d = np.load(inp)
    n_cases = int(d["n_cases"])
    algos = {
        "project-out": ProjectOutInverseCompositional,
        "alternating": AlternatingInverseCompositional,
        "wiberg": WibergInverseCompositional,
    }
    result = {name: {"ms": [], "err": []} for name in algos}
    result["build_s"] = []
    for k in range(n_cases):
        train = [
            to_image(im, s)
            for im, s in zip(d[f"train_images_{k}"], d[f"train_shapes_{k}"], strict=False)
        ]
        t0 = time.perf_counter()
        aam = HolisticAAM(
            train,
            group="PTS",
            holistic_features=lambda x: x,
            diagonal=int(d["diagonal"]),
            scales=(1.0,),
            max_shape_components=int(d["n_shape"]),
            max_appearance_components=int(d["n_appearance"]),
            verbose=False,
        )
        result["build_s"].append(time.perf_counter() - t0)
        test = to_image(d[f"test_image_{k}"])
        truth = d[f"test_truth_{k}"]
        for name, cls in algos.items():
            fitter = LucasKanadeAAMFitter(
                aam,
                lk_algorithm_cls=cls,
                n_shape=int(d["n_shape"]),
                n_appearance=int(d["n_appearance"]),
            )
            for init in d[f"inits_{k}"]:
                shape = PointCloud(init[:, ::-1].copy())
                t0 = time.perf_counter()
                fr = fitter.fit_from_shape(test, shape, max_iters=int(d["max_iters"]))
                ms = (time.perf_counter() - t0) * 1e3
                pts = fr.final_shape.points[:, ::-1]
                result[name]["ms"].append(ms)
                result[name]["err"].append(float(np.linalg.norm(pts - truth, axis=1).mean()))
    with open(out, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
