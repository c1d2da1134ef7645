"""Shared fixtures: the real data in ../shared/data (relative to the repository root)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def clip_frames(name: str, indices) -> list[np.ndarray]:
    """RGB frames of ``videos/<name>.mp4`` at the sorted distinct ``indices`` (the one frame
    reader of the tests)."""
    from aamclone.video import read_frames

    want = sorted({int(i) for i in indices})
    return [f.image for f in read_frames(DATA / "videos" / f"{name}.mp4", want)]


def clip_length(name: str) -> int:
    """Number of frames of ``videos/<name>.mp4``."""
    from aamclone.video import count_frames

    return count_frames(DATA / "videos" / f"{name}.mp4")


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        raise FileNotFoundError(f"test data not found at {DATA} (expected ../shared/data)")
    return DATA


def imm_person(person: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The 10 images (RGB) and 73-point shapes of IMM person ``person`` (1..12)."""
    from aamclone.landmarks import read_landmarks
    from aamclone.video import read_image

    images, shapes = [], []
    for i in range(1, 11):
        stem = f"{person:02d}_{i:02d}"
        images.append(read_image(DATA / "imm_frontal" / "images" / f"{stem}.jpg"))
        shapes.append(read_landmarks(DATA / "imm_frontal" / "asf" / f"{stem}.asf"))
    return images, shapes


@pytest.fixture(scope="session")
def imm1() -> tuple[list[np.ndarray], list[np.ndarray]]:
    return imm_person(1)


@pytest.fixture(scope="session")
def imm1_model(imm1):
    from aamclone.model import build_aam

    images, shapes = imm1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return build_aam(images[:9], shapes[:9])


@pytest.fixture(scope="session")
def videos(data_dir) -> Path:
    return data_dir / "videos"


@pytest.fixture(scope="session")
def clone_models(tmp_path_factory, videos) -> dict[str, tuple[str, object]]:
    """Saved models (path, AAM) of lp_d18 (source) and lp_d10, lp_d0 (targets), canonical frame.

    Built once for every command-line test module that needs them.
    """
    from aamclone.model import save_aam
    from aamclone.training import build_from_media

    folder = tmp_path_factory.mktemp("clone_models")
    out = {}
    for name, n in (("d18", 15), ("d10", 12), ("d0", 12)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # 12 frames: fewer than recommended
            model, _, _ = build_from_media(videos / f"lp_{name}.mp4", n_frames=n)
        save_aam(model, folder / f"{name}.aam")
        out[name] = (str(folder / f"{name}.aam"), model)
    return out


def make_hd_clip(src: Path, dst: Path, **options) -> Path:
    """``scripts/make_hd_clip.py``'s HD version of a shared clip (see that script)."""
    import importlib.util

    script = Path(__file__).resolve().parents[1] / "scripts" / "make_hd_clip.py"
    spec = importlib.util.spec_from_file_location("make_hd_clip", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.make_hd_clip(src, dst, **options)


@pytest.fixture(scope="session")
def hd_clips(tmp_path_factory, videos) -> dict[str, Path]:
    """lp_d3's first 150 frames in a 1920x1080 frame at a third of its height, as it is and
    with the head turned 25 degrees by warping."""
    folder = tmp_path_factory.mktemp("hd")
    return {
        "hd": make_hd_clip(videos / "lp_d3.mp4", folder / "hd.mp4", frames=150),
        "hd_yaw": make_hd_clip(videos / "lp_d3.mp4", folder / "hd_yaw.mp4", frames=150, yaw=25),
    }


#: The name and port the live server's test clients ask for (one the server answers to).
LOCAL_HOST = "127.0.0.1:8000"


def live_client(app, host: str = LOCAL_HOST):
    """A test client of ``aamclone live``'s app that asks for the server as ``host`` (in
    Host), WebSockets included: Starlette's client takes their Host from the URL only."""
    from fastapi.testclient import TestClient

    class Client(TestClient):
        def websocket_connect(self, url, *args, **kwargs):
            return super().websocket_connect(url if "://" in url else f"ws://{host}{url}",
                                             *args, **kwargs)

    return Client(app, base_url=f"http://{host}")
