"""The ``compare`` (Figure-4-like sheet) and ``evaluate`` commands on real video.

Source lp_d18.mp4 (7 s, 480x480; mouth wide open around frames 64-84 and 116-152), targets
lp_d10 and lp_d0. Landmarks and embeddings are dlib's (pseudo-labels, not ground truth).
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from aamclone.cli import main
from aamclone.clone import METHODS
from aamclone.evaluate import (
    FEATURES,
    GAZE,
    CloneEvaluation,
    FeatureAgreement,
    PairEvaluation,
    format_matrix,
    mouth_shape,
    pick_expression_frames,
)
from aamclone.landmarks import get_landmarker, mouth_opening
from aamclone.video import read_frames, read_image

GAP, CAPTION, TITLE = 6, 22, 30  # render.grid's gap; compare's caption bar and title heights


@pytest.fixture(scope="module")
def models(clone_models):
    """Model paths of the source (lp_d18) and the two targets."""
    return {name: path for name, (path, _) in clone_models.items()}


def source_args(videos, models, *targets):
    return [str(videos / "lp_d18.mp4"), "--source-model", models["d18"],
            *[a for t in targets for a in ("--target", models[t])]]


def tile_runs(profile: np.ndarray, min_len: int) -> int:
    """Number of runs of True at least ``min_len`` long."""
    edges = np.diff(np.concatenate([[0], profile.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return int(((ends - starts) >= min_len).sum())


def check_grid(sheet: np.ndarray, n_rows: int, n_cols: int, tile: int) -> None:
    """The sheet is a title over ``n_rows`` x ``n_cols`` captioned tiles on white."""
    cell_h = tile + CAPTION
    assert sheet.shape == (TITLE + GAP + n_rows * (cell_h + GAP), GAP + n_cols * (tile + GAP), 3)
    body = sheet[TITLE:]
    ink = body.min(axis=2) < 250
    # Independently of the arithmetic: count the tiles between white gaps.
    assert tile_runs(ink.any(axis=0), tile // 2) == n_cols
    assert tile_runs(ink.any(axis=1), tile // 2) == n_rows


def test_pick_frames_spreads_expressions():
    # Mouth openings 0 (most frames), 0.3 and 0.6: all three levels are picked, in frame order.
    feats = {i: np.array([0.0, 1.0, 0.3, 0.5]) for i in range(100)}
    for i in range(40, 50):
        feats[i] = np.array([0.3, 1.0, 0.3, 0.5])
    for i in range(70, 80):
        feats[i] = np.array([0.6, 1.0, 0.3, 0.5])
    feats[90] = np.full(4, np.nan)  # no face: never picked
    picks = pick_expression_frames(feats, 3, min_gap=5)
    assert picks == sorted(picks) and len(picks) == 3
    assert {feats[i][0] for i in picks} == {0.0, 0.3, 0.6}
    assert 90 not in pick_expression_frames(feats, 10, min_gap=5)
    assert pick_expression_frames({}, 3) == []


def test_compare_chooses_varied_frames(videos, models, tmp_path, capsys):
    out = tmp_path / "fig.png"
    rc = main(["compare", *source_args(videos, models, "d10", "d0"), "-o", str(out),
               "--n-frames", "3", "--tile", "120"])
    assert rc == 0
    text = capsys.readouterr().out
    # Per target: each method with the real-texture renderer, then with the paper's AAM one.
    check_grid(read_image(out), 1 + 3, 1 + 3 * 2 * 2, 120)
    assert "x 3 method(s) x 2 renderers" in text
    picks = [int(v) for v in re.search(r"frames ([\d, ]+) of 216", text).group(1).split(",")]
    assert len(picks) == 3 and picks == sorted(picks)
    # The automatic choice spans closed to wide open: measured 95, 122, 204 (dlib gaps 0.17,
    # 0.50, 0.01 inter-ocular distances).
    lm = get_landmarker("dlib")
    gaps = [mouth_opening(lm(f.image).points) for f in read_frames(videos / "lp_d18.mp4", picks)]
    assert max(gaps) > 0.4 and min(gaps) < 0.1, gaps


def test_compare_given_frames_one_method(videos, models, tmp_path, capsys):
    out = tmp_path / "fig.png"
    rc = main(["compare", *source_args(videos, models, "d10", "d0"), "-o", str(out),
               "--frames", "125,10", "--method", "map-residual", "--tile", "96",
               "--renderer", "texture"])
    assert rc == 0
    assert "frames 10, 125 of 126" in capsys.readouterr().out  # tracked up to the last asked
    check_grid(read_image(out), 1 + 2, 1 + 1 * 2, 96)


def test_compare_errors(videos, models, tmp_path, capsys, data_dir):
    out = tmp_path / "fig.png"

    def fails(*args, needle):
        rc = main(["compare", *args, "-o", str(out)])
        err = capsys.readouterr().err
        assert rc == 1 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert needle in err, err
        assert not out.exists()

    fails(*source_args(videos, models, "d10"), "--frames", "5,400", needle="no frame 400")
    fails(*source_args(videos, models), "--target", str(tmp_path / "nope.aam"),
          needle="no such model file")
    fails(str(tmp_path / "none.mp4"), "--source-model", models["d18"], "--target",
          models["d10"], needle="none.mp4")
    imm = tmp_path / "imm.aam"
    images = sorted((data_dir / "imm_frontal" / "images").glob("01_0*.jpg"))
    assert main(["build", *map(str, images), "--landmarks", str(data_dir / "imm_frontal" / "asf"),
                 "-o", str(imm), "--no-sheet"]) == 0
    capsys.readouterr()
    fails(*source_args(videos, models), "--target", str(imm), needle="landmark scheme")
    with pytest.raises(SystemExit):  # argparse: bad frame list
        main(["compare", *source_args(videos, models, "d10"), "-o", str(out), "--frames", "a"])
    assert not out.exists()


def test_evaluate_tables_and_json(videos, models, tmp_path, capsys):
    js = tmp_path / "ev.json"
    rc = main(["evaluate", *source_args(videos, models, "d10", "d0"), "--max-frames", "130",
               "--every", "13", "--json", str(js)])
    assert rc == 0
    text = capsys.readouterr().out
    print(text)
    for name in ("d10", "d0"):
        for m in METHODS:
            assert f"lp_d18.mp4 -> {name}, {m}\n" in text
    assert text.count("two people, displacements measured from the target's mouth and eye "
                      "openings") == 2
    summary = text[text.index("summary"):text.index("wrote")].splitlines()
    assert all(h in summary[1] for h in ("mouth-open r", "mouth-open amp", "width r", "eyes r",
                                          "brows r", "d target", "d source", "as target",
                                          "sharpness", "no face"))
    rows = [r.split() for r in summary[3:] if r.strip()]
    assert [(r[0], r[1]) for r in rows] == [(n, m) for n in ("d10", "d0") for m in METHODS]
    assert all(r[-1] == "0/10" for r in rows)  # a face found in every clone frame

    doc = json.loads(js.read_text())
    assert doc["evaluated_frames"] == list(range(0, 130, 13)) and doc["frames_cloned"] == 130
    assert set(doc["results"]) == {"d10", "d0"}
    for name in ("d10", "d0"):
        assert doc["targets"][name]["reference"].startswith("12 training frames")
        # Different people: the mapping measured from the target's openings only.
        assert doc["targets"][name]["portrait_distance"] > 0.6
        assert doc["targets"][name]["one_person"] == 0.0
        assert set(doc["results"][name]) == set(METHODS)
        for m in METHODS:
            r = doc["results"][name][m]
            assert r["n_frames"] == 10 and set(r["features"]) == {*FEATURES, GAZE}
            assert len(r["per_frame"]["clone_features"]) == 10
            mouth = r["features"]["mouth_opening"]
            # Frames 65, 78 and 117 open the mouth. Measured (all methods): mouth-opening
            # correlation 0.79-0.83, amplitude ratio 0.60-1.08 (d0 map lowest); recognised as
            # the target 100%; distance to target 0.29-0.39 vs to source 0.85-0.91; sharpness
            # ratio 0.09-0.18 with the paper's rendering, about 1 with the real texture.
            assert mouth["correlation"] > 0.6, (name, m, mouth)
            assert mouth["amplitude_ratio"] > 0.4, (name, m, mouth)
            assert r["recognised_as_target"] > 0.8, (name, m)
            assert r["distance_to_target"] < r["distance_to_source"]
            # Real-texture clones are about as sharp as the real frames (the paper's rendering
            # was far softer); much sharper would be artificial.
            assert 0.02 < r["sharpness_ratio"] < 1.5


def test_evaluate_one_method_without_identity(videos, models, tmp_path, capsys):
    rc = main(["evaluate", *source_args(videos, models, "d0"), "--method", "map",
               "--max-frames", "12", "--every", "4", "--no-identity"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "lp_d18.mp4 -> d0, map\n" in text and "substitute" not in text
    assert "evaluated every 4th: 3 frames" in text


def test_evaluate_errors(videos, models, tmp_path, capsys):
    js = tmp_path / "ev.json"

    def fails(*args, needle):
        rc = main(["evaluate", *args, "--json", str(js)])
        err = capsys.readouterr().err
        assert rc == 1 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert needle in err, err
        assert not js.exists()

    fails(*source_args(videos, models, "d10"), "--every", "0", needle="--every")
    fails(*source_args(videos, models), "--target", str(tmp_path / "nope.mp4"),
          needle="no such target")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video" * 50)
    fails(str(bad), "--source-model", models["d18"], "--target", models["d10"],
          needle="bad.mp4")


def test_mouth_shape_is_measured_at_the_sources_widest_frames():
    # Source: 30 frames, the mouth opens to 0.5 IOD on frames 10-14 at width 1 (an "oh" of
    # 0.5); elsewhere shut. A clone that opens as far but twice as wide has half the shape.
    src = np.tile([0.0, 1.0, 0.3, 0.4], (30, 1))
    src[10:15, 0] = 0.5
    wide = src.copy()
    wide[:, 1] = 2.0
    ratio, frames = mouth_shape(src, widest=5)
    assert sorted(frames) == list(range(10, 15)) and ratio == pytest.approx(0.5)
    assert mouth_shape(wide, order=frames)[0] == pytest.approx(0.25)
    src[12] = np.nan  # no face there: the next widest frames are taken instead
    ratio, frames = mouth_shape(src, widest=5)
    assert 12 not in frames and len(frames) == 5


def _pair(eyes_r: float, eyes_retest: float) -> PairEvaluation:
    """A pair meeting every goal but perhaps the eyes' correlation."""
    good = FeatureAgreement(0.95, 1.0, 0.05, 0.05, 30)
    features = {f: good for f in (*FEATURES, GAZE)}
    features["eye_opening"] = FeatureAgreement(eyes_r, 1.0, 0.03, 0.03, 30)
    ev = CloneEvaluation(features, 30, [], [], 0.3, 0.7, 1.0, 0.3, 0.9, 90.0, 100.0, 0.6, {})
    retest = dict.fromkeys(FEATURES, 0.98) | {"eye_opening": eyes_retest}
    return PairEvaluation("drv", "tgt", "video", ev, 0.4, 0.4, 1.0, 1.0,
                          source_retest=retest)


def test_matrix_marks_a_correlation_the_source_cannot_show():
    """An eye correlation under its goal is a failure (!) where the source's eyes move beyond
    the landmarker's noise (retest r over the goal), and not measurable (~) where they do not:
    counted apart, and the pair meets every *measurable* goal."""
    text = format_matrix([_pair(0.2, 0.95), _pair(0.2, 0.33), _pair(0.9, 0.33)])
    rows = [r for r in text.splitlines() if r.startswith("drv ")]
    assert "0.20!" in rows[0] and "0.20~" in rows[1] and "0.90 " in rows[2]
    assert "eyes r 1 (~ 1)" in text
    assert "every goal: 1; every measurable goal: 2" in text
    assert re.search(r"drv\s+mouth 0.98, width 0.98, eyes 0.33, brows 0.98", text)


def test_evaluate_matrix_of_sources_onto_videos_and_photos(videos, models, data_dir, tmp_path,
                                                           capsys):
    import shutil

    kept = tmp_path / "models"
    kept.mkdir()
    for name in ("d18", "d10"):  # the module's models, under the names of their clips
        shutil.copy(models[name], kept / f"lp_{name}.aam")
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copy(data_dir / "london" / "neutral" / "173_03.jpg", photos)
    sheets, js = tmp_path / "sheets", tmp_path / "matrix.json"
    rc = main(["evaluate", "--matrix", str(videos / "lp_d18.mp4"), "--target",
               str(videos / "lp_d10.mp4"), "--one-shot", str(photos), "--models", str(kept),
               "--max-frames", "90", "--every", "3", "--sheets", str(sheets),
               "--json", str(js)])
    assert rc == 0
    out = capsys.readouterr()
    text = out.out
    print(text)
    assert "building lp_" not in out.err  # both clips' models were taken from --models
    rows = [r.split() for r in text.splitlines() if r.startswith("lp_d18 ")]
    assert [r[:3] for r in rows] == [["lp_d18", "lp_d10", "video"],
                                     ["lp_d18", "173_03", "photo"]]
    assert "2 pairs; meeting each goal" in text
    doc = json.loads(js.read_text())
    assert [(p["target"], p["kind"]) for p in doc["pairs"]] == [("lp_d10", "video"),
                                                                ("173_03", "photo")]
    assert "source retest r" in text
    for p in doc["pairs"]:
        assert p["frames"] == list(range(0, 90, 3))
        # Read twice (two boxes), lp_d18's wide-opening mouth is the same (measured 0.99+).
        assert p["source_retest"]["mouth_opening"] > 0.95
        # lp_d18 opens its mouth wide around frame 64-84: the shape is measured there, and
        # the clones follow its opening (measured: r 0.9 and more).
        assert 0.2 < p["mouth_shape_source"] < 1.0 and 0.3 < p["mouth_shape_ratio"] < 2.0
        # The mapping itself keeps the driver's shape (MouthAspect; measured 0.97-1.06 for
        # vr2 and lp_d6 onto ten London photos, where dlib read the clones 0.37-0.92).
        assert 0.8 < p["mouth_shape_mapped_ratio"] < 1.25
        assert p["features"]["mouth_opening"]["correlation"] > 0.7
        assert p["recognised_as_target"] > 0.8
        assert 0.2 < p["flicker_ratio"] < 5
    for target in ("lp_d10", "173_03"):
        sheet = read_image(sheets / f"lp_d18_{target}.png")
        # Two rows (source above clone) of five expressions, each tile at the frames' own
        # scale: lp_d18's face is about 200 px across in its 480 px frames, the tile 1.7 times.
        assert sheet.shape[0] > 2 * 300 and sheet.shape[1] > 5 * 300


def test_evaluate_matrix_errors(videos, models, tmp_path, capsys):
    def fails(*args, needle):
        rc = main(["evaluate", *args])
        err = capsys.readouterr().err
        assert rc == 1 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert needle in err, err

    fails("--matrix", str(videos / "lp_d18.mp4"), "--drivers", "nobody", needle="nobody")
    fails("--matrix", str(tmp_path / "none.mp4"), needle="none.mp4")
    empty = tmp_path / "empty"
    empty.mkdir()
    fails("--matrix", str(videos / "lp_d18.mp4"), "--one-shot", str(empty), needle="no photos")
