"""The ``clone`` command on real video: outputs, layouts, audio, errors, and the mouth opening.

Source lp_d18.mp4 (7 s, 480x480, AAC audio; it opens the mouth wide around frames 64-84 and
116-152, widest at 123-125); targets lp_d10 (a woman, 512x512) and lp_d0 (a man, 512x512), whose
rendered open mouths dlib reads reliably. Landmarks are dlib's (pseudo-labels, not ground truth).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from aamclone.cli import main
from aamclone.landmarks import get_landmarker, mouth_opening
from aamclone.video import count_frames, open_frames, read_frames


@pytest.fixture(scope="module")
def models(clone_models):
    """Paths and models: the source (lp_d18) and two targets, on the canonical frame."""
    return clone_models


@pytest.fixture(scope="module")
def lm():
    return get_landmarker("dlib")


def clone(videos, models, out, *targets, extra=()):
    return main(["clone", str(videos / "lp_d18.mp4"), "--source-model", models["d18"][0],
                 *[a for t in targets for a in ("--target", t)], "-o", str(out), *extra])


def portrait_size(model) -> tuple[int, int]:
    h, w = model.portrait[0].shape[:2]
    return (w, h)


def test_one_target_is_exactly_the_output(videos, models, tmp_path, capsys):
    out = tmp_path / "clone.mp4"
    assert clone(videos, models, out, models["d10"][0], extra=["--max-frames", "12"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clone.mp4"]
    with open_frames(out) as f:
        assert f.size == portrait_size(models["d10"][1]) == (512, 512)
        assert f.has_audio  # lp_d18's AAC track is kept
    assert count_frames(out) == 12
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed
    # How long after the command started the first frame came out (this test's process
    # started long before: only its form is checked).
    assert re.search(r"12 frames in .*; the first frame \d+\.\d\d s after the start", printed)


def test_two_targets_one_file_each(videos, models, tmp_path):
    out = tmp_path / "out.mp4"
    assert clone(videos, models, out, models["d10"][0], models["d0"][0],
                 extra=["--max-frames", "10"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out_d0.mp4", "out_d10.mp4"]
    for name in ("d10", "d0"):
        path = tmp_path / f"out_{name}.mp4"
        with open_frames(path) as f:
            assert f.size == portrait_size(models[name][1])
            assert f.has_audio
        assert count_frames(path) == 10


@pytest.mark.parametrize("layout, size", [("side-by-side", (1440, 480)), ("grid", (960, 960))])
def test_combined_layouts_make_one_file(videos, models, tmp_path, layout, size):
    # Source 480x480 and two 512x512 targets, all scaled to 480 high; grid: 2 x 2 cells.
    out = tmp_path / "both.mp4"
    assert clone(videos, models, out, models["d10"][0], models["d0"][0],
                 extra=["--layout", layout, "--max-frames", "6"]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["both.mp4"]
    with open_frames(out) as f:
        assert f.size == size
    assert count_frames(out) == 6


def test_video_target_is_built_on_the_fly(videos, models, tmp_path, capsys):
    out = tmp_path / "fly.mp4"
    assert clone(videos, models, out, str(videos / "lp_d0.mp4"), extra=["--max-frames", "8"]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["fly.mp4"]
    with open_frames(out) as f:
        assert f.size == (512, 512)
    assert count_frames(out) == 8
    assert f"wrote {out}" in capsys.readouterr().out


def _fails(capsys, rc, *needles):
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


def test_errors(videos, models, tmp_path, capsys, data_dir, lm):
    out = tmp_path / "out" / "clone.mp4"
    # A 73-point hand-labelled IMM model: another landmark scheme and number of points.
    imm = tmp_path / "imm.aam"
    images = sorted((data_dir / "imm_frontal" / "images").glob("01_0*.jpg"))
    assert main(["build", *map(str, images), "--landmarks", str(data_dir / "imm_frontal" / "asf"),
                 "-o", str(imm), "--no-sheet"]) == 0
    capsys.readouterr()
    _fails(capsys, clone(videos, models, out, str(imm), extra=["--max-frames", "3"]),
           "landmark scheme", "number of points 68 vs 73")
    # Missing targets, as a model or as media.
    _fails(capsys, clone(videos, models, out, str(tmp_path / "nope.aam")), "no such model file")
    _fails(capsys, clone(videos, models, out, str(tmp_path / "nope.mp4")), "no such target")
    # An unreadable source.
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"this is not a video" * 100)
    rc = main(["clone", str(bad), "--source-model", models["d18"][0], "--target",
               models["d10"][0], "-o", str(out)])
    _fails(capsys, rc, "bad.mp4")
    rc = main(["clone", str(tmp_path / "missing.mp4"), "--source-model", models["d18"][0],
               "--target", models["d10"][0], "-o", str(out)])
    _fails(capsys, rc, "missing.mp4")
    assert not out.parent.exists() or not any(out.parent.iterdir())


def test_target_built_with_own_frame_is_refused(videos, models, tmp_path, capsys):
    own = tmp_path / "own.aam"
    assert main(["build", str(videos / "lp_d0.mp4"), "--own-frame", "--frames", "8",
                 "--no-sheet", "-o", str(own)]) == 0
    capsys.readouterr()
    out = tmp_path / "clone.mp4"
    _fails(capsys, clone(videos, models, out, str(own), extra=["--max-frames", "3"]),
           "cannot be mapped", "reference frame")
    assert not out.exists()


def test_wide_open_mouth_opens_the_targets_mouths(videos, models, tmp_path, lm):
    """The source's widest-open frames open both targets' mouths as wide, map-residual's no less.

    Measured on the rendered frames with dlib, mean of the three frames; the numbers of one
    run with the models built here are in the comments at the assertions.
    """
    # The source's three widest-open frames (dlib on the real frames 100..129).
    src = {f.index: mouth_opening(lm(f.image).points)
           for f in read_frames(videos / "lp_d18.mp4", range(100, 130))}
    widest = sorted(src, key=src.get)[-3:]
    assert sorted(widest) == [123, 124, 125] and min(src[i] for i in widest) > 0.5  # 0.53-0.57
    closed = [0, 5, 10]  # source gap 0.02 at these frames
    got = {}
    for method in ("map", "map-residual"):
        out = tmp_path / f"{method}.mp4"
        assert clone(videos, models, out, models["d10"][0], models["d0"][0],
                     extra=["--method", method, "--max-frames", "130"]) == 0
        for name in ("d10", "d0"):
            frames = read_frames(tmp_path / f"{method}_{name}.mp4", closed + widest)
            gaps = []
            for f in frames:
                found = lm(f.image)
                assert found is not None, f"{name} {method} frame {f.index}: no face"
                gaps.append(mouth_opening(found.points))
            got[name, method] = (float(np.mean(gaps[:3])), float(np.mean(gaps[3:])),
                                 float(np.max(gaps[3:])))
    print({k: tuple(round(v, 3) for v in vals) for k, vals in got.items()})
    for name in ("d10", "d0"):
        for method in ("map", "map-residual"):
            shut, wide, _ = got[name, method]
            # Measured: closed 0.006-0.064 (d0's lips rest slightly apart); wide 0.49-0.54,
            # as wide as the source's 0.53-0.57 (before the openings reference parted the lips
            # as the target's mean: 0.38-0.45).
            assert shut < 0.12, (name, method, shut)
            assert wide > 0.4 and wide > shut + 0.3, (name, method, shut, wide)
        # Measured: map-residual opens as wide as map, within dlib's noise. Over shown upper
        # teeth dlib puts the upper lip at the teeth's top on one frame and at their bottom
        # on the next (d10, map-residual: 0.48, 0.45, 0.57 for mouths drawn alike; the
        # widest of the three 0.57 against map's 0.54 with the appearance measured from the
        # models' means, 0.50 against 0.54 from their portraits, the frames alike to the eye),
        # so the three frames' means are compared: d10 0.488 vs 0.507, d0 0.530 vs 0.542.
        assert got[name, "map-residual"][1] > got[name, "map"][1] - 0.03, got


def test_the_clone_command_imports_no_scipy_spatial_before_its_tracking_process_starts():
    """scipy.spatial takes 0.3 s to import. ``aamclone clone`` forks its tracking process
    (which then loads dlib's files, the start-up's longest wait) once its source model is
    loaded; what the command imports up to then is on the path of every start-up. The scene's
    set-up, after the fork, imports scipy.spatial for its hull and triangulation."""
    import subprocess
    import sys

    code = ("import sys; import aamclone.cli._clone, aamclone.session, aamclone.model; "
            "print('scipy.spatial' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"
