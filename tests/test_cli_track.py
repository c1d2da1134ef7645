"""The ``track`` command on real video: CSV layout, overlay video, errors."""

from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest

from aamclone.cli import main
from aamclone.video import count_frames


@pytest.fixture(scope="module")
def d18_model(clone_models):
    return clone_models["d18"]


def test_track_writes_csv_and_overlay(data_dir, tmp_path, d18_model, capsys):
    model_path, model = d18_model
    out, overlay = tmp_path / "track.csv", tmp_path / "overlay.mp4"
    rc = main(["track", str(data_dir / "videos" / "lp_d18.mp4"), "--model", str(model_path),
               "-o", str(out), "--overlay", str(overlay), "--max-frames", "40"])
    assert rc == 0
    rows = list(csv.reader(out.open()))
    header, body = rows[0], rows[1:]
    assert header[:5] == ["frame", "time", "status", "quality", "track_ms"]
    assert header[5:7] == ["x0", "y0"] and header[5 + 2 * 67 : 5 + 2 * 68] == ["x67", "y67"]
    assert header[141:145] == ["scale", "angle", "tx", "ty"]
    assert f"p{model.shape_model.n_params - 1}" in header and "lambda0" in header
    assert len(body) == 40 and all(len(r) == len(header) for r in body)
    assert [int(r[0]) for r in body] == list(range(40))
    assert body[0][2] == "redetected" and all(r[2] == "tracked" for r in body[1:])
    pts = np.array([[float(v) for v in r[5:141]] for r in body])
    assert np.all(np.isfinite(pts)) and pts.min() > 0 and pts.max() < 480
    assert count_frames(overlay) == 40
    assert "40 frames" in capsys.readouterr().out


def test_track_a_folder_of_frames(data_dir, tmp_path, d18_model):
    from aamclone.video import read_frames, write_image

    folder = tmp_path / "frames"
    folder.mkdir()
    for f in read_frames(data_dir / "videos" / "lp_d18.mp4", range(0, 60, 6)):
        write_image(folder / f"f{f.index}.png", f.image)
    # One frame with no face in the middle.
    write_image(folder / "f31.png", np.full((480, 480, 3), 128, np.uint8))
    out = tmp_path / "t.csv"
    assert main(["track", str(folder), "--model", str(d18_model[0]), "-o", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 11
    status = [r["status"] for r in rows]
    assert status[6] == "lost" and rows[6]["x0"] == "nan"  # f31 sorts after f30 (natural order)
    assert status[7] == "redetected"


def test_track_errors(data_dir, tmp_path, capsys):
    out = tmp_path / "t.csv"
    assert main(["track", str(tmp_path / "nope.mp4"), "--model", str(tmp_path / "m.aam"),
                 "-o", str(out)]) == 1
    assert "no such model file" in capsys.readouterr().err
    # A 73-point hand-labelled model cannot be tracked with the 68-point landmarker.
    imgs = tmp_path / "imm"
    imgs.mkdir()
    for i in range(1, 6):
        shutil.copy(data_dir / "imm_frontal" / "images" / f"01_{i:02d}.jpg", imgs)
    assert main(["build", str(imgs), "--landmarks", str(data_dir / "imm_frontal" / "asf"),
                 "-o", str(tmp_path / "imm.aam"), "--no-sheet"]) == 0
    capsys.readouterr()
    rc = main(["track", str(data_dir / "videos" / "lp_d18.mp4"), "--model",
               str(tmp_path / "imm.aam"), "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "landmark scheme" in err and "Traceback" not in err
    assert not out.exists()
