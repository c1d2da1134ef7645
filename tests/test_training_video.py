"""Person models from video and photos with automatic landmarks (issue 3), on real data."""

from __future__ import annotations

import shutil
import warnings

import av
import numpy as np
import pytest

from aamclone.cli import main
from aamclone.errors import MediaError, NoFaceError, TrainingDataError
from aamclone.landmarks import get_landmarker, interocular_distance, mouth_opening
from aamclone.model import load_aam
from aamclone.training import (
    build_from_media,
    canonical_frame,
    choose_frames,
    choose_portrait,
    neutrality,
    normalised_shape,
    scan_frames,
    usable_frames,
)
from aamclone.video import VideoWriter, count_frames, read_frames, read_image


@pytest.fixture(scope="module")
def landmarker():
    return get_landmarker("dlib")


def _held_out_errors(model, frames, landmarker):
    shape_err, app_err = [], []
    for f in frames:
        found = landmarker(f.image)
        assert found is not None
        params = model.project(f.image, found.points)
        rec = model.shape_in_image(params)
        shape_err.append(
            np.linalg.norm(rec - found.points, axis=1).mean() / interocular_distance(found.points)
        )
        vec = model.sample(f.image, found.points)
        app_err.append(np.sqrt(((model.appearance_model.instance(params.lam) - vec) ** 2).mean()))
    return np.array(shape_err), np.array(app_err)


@pytest.mark.parametrize("video", ["lp_d18", "lp_d3", "lp_d20"])
def test_model_from_video_reconstructs_unchosen_frames(data_dir, landmarker, video):
    path = data_dir / "videos" / f"{video}.mp4"
    model, selection, images = build_from_media(path, n_frames=15)
    assert len(selection.chosen) == len(images) == model.info["n_images"] == 15
    assert model.scheme == "ibug68" and model.n_points == 68
    assert model.frame.same_as(canonical_frame())  # mappable onto every other default model
    n = count_frames(path)
    test = [i for i in np.linspace(3, n - 3, 40).astype(int)
            if min(abs(i - c) for c in selection.chosen) > 3][::2][:10]
    assert len(test) >= 6
    shape_err, app_err = _held_out_errors(model, read_frames(path, test), landmarker)
    # Measured: median shape error 0.010-0.012 IOD, max 0.018-0.024; appearance 4-6 levels.
    assert np.median(shape_err) < 0.02 and shape_err.max() < 0.04, shape_err
    assert np.median(app_err) < 9.0 and app_err.max() < 14.0, app_err


def test_chosen_frames_cover_the_range_of_expression(data_dir, landmarker):
    path = data_dir / "videos" / "lp_d18.mp4"
    stats, seen, _ = scan_frames(path, landmarker)
    assert seen == count_frames(path) and len(stats) == seen
    picks, _ = choose_frames(stats, 15)
    assert len(picks) == 15

    shapes = np.stack([normalised_shape(s.points) for s in stats])

    def covering_radius(idx):
        # The worst-covered frame: its distance to the nearest chosen frame (aligned shapes).
        return np.linalg.norm(shapes[:, None] - shapes[idx][None], axis=2).min(axis=1).max()

    even = np.linspace(0, len(stats) - 1, 15).astype(int)
    # Farthest-point sampling leaves no expression far from the training set; evenly spaced
    # frames do (measured 0.30 vs 0.51 IOD-normalised units).
    assert covering_radius(picks) < 0.8 * covering_radius(even)
    frames = [stats[i].index for i in picks]
    assert max(frames) - min(frames) > 0.5 * seen


def test_portrait_is_the_persons_neutral_face(data_dir, landmarker):
    """Every clone is drawn from the portrait. lp_d3 talks, frowns and looks surprised; the
    frame nearest her training frames' mean shape (the old choice) showed her surprised, mouth
    open, looking aside: less neutral than 84% of her frames."""
    path = data_dir / "videos" / "lp_d3.mp4"
    stats, _, _ = scan_frames(path, landmarker)
    usable, _ = usable_frames(stats)
    score = neutrality([stats[i] for i in usable])
    best = choose_portrait(stats, usable)
    model, selection, _ = build_from_media(path, n_frames=15)
    assert len(selection.chosen) == model.info["n_images"] == 15
    chosen = model.info["frames"][model.info["portrait"]]
    assert chosen == stats[best].index and chosen in selection.chosen
    assert np.allclose(model.portrait[1], stats[best].points)
    # Measured: mouth closed (0.01 IOD), more neutral than 95% of the 310 usable frames
    # (score 7.5; the median frame's 14.3; the most neutral are in the blurrier half). The
    # old portrait: 0.28 IOD open, score 33.9.
    assert mouth_opening(model.portrait[1]) < 0.03
    mine = score[usable.index(best)]
    assert (score < mine).mean() < 0.1, (score < mine).mean()
    # ... and the sharper half of the frames it was chosen from.
    sharp = np.array([stats[i].sharpness for i in usable])
    assert stats[best].sharpness >= np.median(sharp)


def test_neutrality_ranks_expressions_above_the_rest_face(data_dir, landmarker):
    """An open mouth, a lopsided mouth, raised brows: each makes a face less neutral."""
    from aamclone.landmarks import ibug68_reference
    from aamclone.training import FrameStats

    rest = ibug68_reference()["points"].astype(np.float64)
    iod = interocular_distance(rest)

    def stats_of(points):
        return FrameStats(0, points, 1.0, 1.0, 0.0, np.zeros(1))

    faces = [rest.copy() for _ in range(4)]
    faces[1][[56, 57, 58, 65, 66, 67]] += (0.0, 0.15 * iod)  # the jaw drops: mouth open
    faces[2][48:68] += (0.08 * iod, 0.0)  # the mouth pulled to one side
    faces[3][17:27] -= (0.0, 0.1 * iod)  # brows raised
    # The medians are taken over the faces given: three rest faces keep them at rest.
    score = neutrality([stats_of(f) for f in faces + [rest, rest, rest]])
    assert score[0] == pytest.approx(score[4])
    assert all(score[k] > score[0] + 2.0 for k in (1, 2, 3)), score


def test_model_from_photos_with_automatic_landmarks(data_dir, tmp_path, landmarker):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(1, 10):
        shutil.copy(data_dir / "imm_frontal" / "images" / f"05_{i:02d}.jpg", folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 9 photos: fewer than recommended
        model, selection, _ = build_from_media(folder, n_frames=15)
    assert model.info["n_images"] == 9
    held_out = read_image(data_dir / "imm_frontal" / "images" / "05_10.jpg")
    from aamclone.video import Frame

    shape_err, app_err = _held_out_errors(model, [Frame(0, 0.0, held_out)], landmarker)
    assert shape_err[0] < 0.03 and app_err[0] < 12.0, (shape_err, app_err)


def _noise_video(path, n=12):
    rng = np.random.default_rng(0)
    with VideoWriter(path, 25, (160, 120)) as w:
        for _ in range(n):
            w.write(rng.integers(90, 110, (120, 160, 3), dtype=np.uint8))


def test_no_face_video_is_a_clear_error(tmp_path):
    video = tmp_path / "wall.mp4"
    _noise_video(video)
    with pytest.raises(NoFaceError, match="wall.mp4"):
        build_from_media(video)


def test_bad_sources(tmp_path, data_dir):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(MediaError, match="broken.mp4"):
        build_from_media(bad)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(MediaError, match="empty"):
        build_from_media(empty)
    two = tmp_path / "two"
    two.mkdir()
    for i in (1, 2):
        shutil.copy(data_dir / "imm_frontal" / "images" / f"01_{i:02d}.jpg", two)
    with pytest.raises(TrainingDataError, match="only 2 usable frames of 2"):
        build_from_media(two)


@pytest.mark.parametrize("kind", ["noface", "broken", "empty"])
def test_cli_bad_input_leaves_nothing(tmp_path, capsys, kind):
    if kind == "noface":
        src = tmp_path / "wall.mp4"
        _noise_video(src)
    elif kind == "broken":
        src = tmp_path / "broken.mov"
        src.write_text("not a video")
    else:
        src = tmp_path / "empty"
        src.mkdir()
    out = tmp_path / "out" / "person.aam"
    assert main(["build", str(src), "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("aamclone: error:") and src.name in err[0]
    assert not out.exists() and not (tmp_path / "out" / "person_frames.png").exists()


def test_cli_build_from_video_with_reference(data_dir, tmp_path):
    out_a = tmp_path / "a.aam"
    assert main(["build", str(data_dir / "videos" / "lp_d0.mp4"), "-o", str(out_a),
                 "--frames", "12"]) == 0
    sheet = read_image(tmp_path / "a_frames.png")
    assert sheet.shape[1] > 500
    out_b = tmp_path / "b.aam"
    assert main(["build", str(data_dir / "videos" / "lp_d18.mp4"), "-o", str(out_b),
                 "--frames", "12", "--reference", str(out_a), "--no-sheet"]) == 0
    a, b = load_aam(out_a), load_aam(out_b)
    assert a.frame.same_as(b.frame) and a.info["n_images"] == 12
    assert a.portrait is not None and a.portrait[0].shape == (512, 512, 3)


def test_video_has_audio_probe_works(data_dir):
    # Sanity check of the data itself: the clips decode with PyAV.
    with av.open(str(data_dir / "videos" / "lp_d0.mp4")) as c:
        assert c.streams.video[0].average_rate > 0


def test_build_aam_uses_the_portrait_given(imm1):
    from aamclone.model import build_aam

    images, shapes = imm1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_aam(images[:9], shapes[:9], portrait=4)
        assert model.info["portrait"] == 4
        assert np.array_equal(model.portrait[0], images[4])
        with pytest.raises(TrainingDataError, match="portrait 9 out of range for 9 images"):
            build_aam(images[:9], shapes[:9], portrait=9)
