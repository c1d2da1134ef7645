"""The ``build`` and ``show`` commands, as a user runs them, on real images."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from aamclone.cli import main
from aamclone.model import load_aam
from aamclone.video import read_image


def _imm_folder(data_dir, tmp_path, person=1, n=10):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(1, n + 1):
        shutil.copy(data_dir / "imm_frontal" / "images" / f"{person:02d}_{i:02d}.jpg", folder)
    return folder


def test_build_from_labelled_images_and_show(data_dir, tmp_path, capsys):
    folder = _imm_folder(data_dir, tmp_path)
    out = tmp_path / "person.aam"
    rc = main(["build", str(folder), "--landmarks", str(data_dir / "imm_frontal" / "asf"),
               "-o", str(out)])
    assert rc == 0
    model = load_aam(out)
    assert model.n_points == 73 and model.info["n_images"] == 10
    sheet = read_image(tmp_path / "person_frames.png")
    assert sheet.shape[0] > 200 and sheet.std() > 20
    rc = main(["show", str(out), "-o", str(tmp_path / "sheet.png")])
    assert rc == 0
    img = read_image(tmp_path / "sheet.png")
    assert img.shape[0] > img.shape[1] > 300
    assert "wrote" in capsys.readouterr().out


def test_build_from_four_images_warns(data_dir, tmp_path, capsys):
    folder = _imm_folder(data_dir, tmp_path, person=3, n=4)
    rc = main(["build", str(folder), "--landmarks", str(data_dir / "imm_frontal" / "asf"),
               "-o", str(tmp_path / "few.aam"), "--no-sheet"])
    assert rc == 0
    assert "only 4 images" in capsys.readouterr().err
    assert not (tmp_path / "few_frames.png").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["build", "{tmp}/nothing", "--landmarks", "{tmp}", "-o", "{tmp}/a.aam"],
         "no such file or folder"),
        (["build", "{imgs}", "--landmarks", "{tmp}/empty", "-o", "{tmp}/a.aam"],
         "no image has a landmark file"),
        (["show", "{tmp}/missing.aam", "-o", "{tmp}/s.png"], "no such model file"),
        (["show", "{junk}", "-o", "{tmp}/s.png"], "junk.aam"),
    ],
)
def test_bad_input_is_one_line_error(data_dir, tmp_path, capsys, args, message):
    imgs = _imm_folder(data_dir, tmp_path, n=3)
    (tmp_path / "empty").mkdir()
    junk = tmp_path / "junk.aam"
    junk.write_bytes(b"PK\x03\x04 not really a zip")
    args = [a.format(tmp=tmp_path, imgs=imgs, junk=junk) for a in args]
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 1
    assert message in err
    assert "Traceback" not in err and err.count("\n") <= 2
    assert not (tmp_path / "a.aam").exists() and not (tmp_path / "s.png").exists()


def test_console_script_runs():
    res = subprocess.run([sys.executable, "-m", "aamclone", "--version"],
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0 and "aamclone" in res.stdout


def test_build_with_shared_reference(data_dir, tmp_path):
    a = _imm_folder(data_dir, tmp_path, person=1)
    asf = str(data_dir / "imm_frontal" / "asf")
    assert main(["build", str(a), "--landmarks", asf, "-o", str(tmp_path / "a.aam"),
                 "--no-sheet"]) == 0
    b = tmp_path / "b"
    b.mkdir()
    for i in range(1, 11):
        shutil.copy(data_dir / "imm_frontal" / "images" / f"02_{i:02d}.jpg", b)
    assert main(["build", str(b), "--landmarks", asf, "-o", str(tmp_path / "b.aam"),
                 "--reference", str(tmp_path / "a.aam"), "--no-sheet"]) == 0
    ma, mb = load_aam(tmp_path / "a.aam"), load_aam(tmp_path / "b.aam")
    assert ma.frame.same_as(mb.frame)
    assert np.array_equal(ma.frame.points, mb.frame.points)


def test_help_and_version_do_not_load_the_heavy_modules():
    # Only the chosen command's module is imported: --help answers without numba or dlib.
    code = (
        "import sys; from aamclone.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print('numba' in sys.modules, 'dlib' in sys.modules)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert "build" in res.stdout and "evaluate" in res.stdout
    assert res.stdout.strip().endswith("False False")
