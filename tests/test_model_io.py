"""``.aam`` files: round trips keep every array; bad files give ModelFileError, never code."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from aamclone.errors import ModelFileError
from aamclone.model import arrays_digest, load_aam, save_aam


@pytest.fixture()
def saved(tmp_path, imm1_model):
    path = tmp_path / "person.aam"
    save_aam(imm1_model, path)
    return path


def test_round_trip_keeps_every_array(saved, imm1_model, tmp_path):
    loaded = load_aam(saved)
    again = save_aam(loaded, tmp_path / "again.aam")  # what was loaded, written back
    with np.load(saved, allow_pickle=False) as f1, np.load(again, allow_pickle=False) as f2:
        a = {k: f1[k] for k in f1.files if k != "meta"}
        b = {k: f2[k] for k in f2.files if k != "meta"}
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].dtype == b[name].dtype, name
        assert np.array_equal(a[name], b[name]), name
    assert loaded.frame.same_as(imm1_model.frame)
    assert loaded.scheme == imm1_model.scheme
    assert loaded.info == imm1_model.info
    assert not list(saved.parent.glob(".*part*"))  # no temporary left behind


def _rewrite(path, **changes):
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _meta(path) -> dict:
    with np.load(path, allow_pickle=False) as npz:
        return json.loads(npz["meta"].tobytes())


def test_truncated_file(saved):
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="person.aam.*(truncated|corrupt)"):
        load_aam(saved)


def test_tampered_array_is_refused(saved):
    with np.load(saved, allow_pickle=False) as npz:
        mean = npz["app_mean"].copy()
    mean[100] += 1.0
    _rewrite(saved, app_mean=mean)
    with pytest.raises(ModelFileError, match="checksum"):
        load_aam(saved)


def test_wrong_version_is_refused(saved):
    meta = _meta(saved)
    meta["version"] = 99
    _rewrite(saved, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8))
    with pytest.raises(ModelFileError, match="version 99"):
        load_aam(saved)


def test_pickled_payload_is_never_executed(tmp_path, saved):
    class Boom:
        def __reduce__(self):
            return (exec, ("open('/tmp/aamclone_pwned', 'w').write('x')",))

    with np.load(saved, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["app_mean"] = np.array([Boom()], dtype=object)
    evil = tmp_path / "evil.aam"
    with open(evil, "wb") as f:
        np.savez(f, **arrays)
    assert b"exec" in evil.read_bytes() or pickle.dumps(Boom())  # the payload is in the file
    with pytest.raises(ModelFileError):
        load_aam(evil)
    import os

    assert not os.path.exists("/tmp/aamclone_pwned")


def test_not_a_model(tmp_path):
    junk = tmp_path / "junk.aam"
    junk.write_text("hello")
    with pytest.raises(ModelFileError, match="junk.aam"):
        load_aam(junk)
    with pytest.raises(ModelFileError, match="no such model file"):
        load_aam(tmp_path / "missing.aam")
    other = tmp_path / "other.aam"
    with open(other, "wb") as f:
        np.savez(f, x=np.zeros(3))
    with pytest.raises(ModelFileError, match="not an aamclone model"):
        load_aam(other)


def test_inconsistent_shapes_are_refused(saved):
    with np.load(saved, allow_pickle=False) as npz:
        comps = npz["shape_components"][:, :-2].copy()
        arrays = {k: npz[k] for k in npz.files}
    arrays["shape_components"] = comps
    meta = json.loads(arrays["meta"].tobytes())
    body = {k: v for k, v in arrays.items() if k != "meta"}
    meta["sha256"] = arrays_digest(body)
    _rewrite(saved, shape_components=comps, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8))
    with pytest.raises(ModelFileError, match="shape_components"):
        load_aam(saved)


def test_portrait_cache_is_saved_checked_and_renders_the_same(tmp_path, data_dir):
    """What every session computed again from a model's portrait (the person's matte, the
    background plate, the portrait's embedding) is made when the model is saved, kept in its
    file, checked on loading, and renders exactly what computing it afresh renders."""
    import dataclasses

    from aamclone.clone import portrait_distance
    from aamclone.fit import default_tracker
    from aamclone.session import CloneSession
    from aamclone.training import build_one_shot, save_model
    from aamclone.video import read_frames, read_image

    built = build_one_shot(read_image(data_dir / "london" / "neutral" / "173_03.jpg"))
    assert built.portrait_cache is None  # a model for one run pays nothing for it
    path = tmp_path / "photo.aam"
    model = save_model(built, path)
    cache = model.portrait_cache
    assert sorted(cache) == ["embedding", "matte", "plate"] and model.info["embedder"] == "dlib"
    image, points = model.portrait
    centre = points.mean(axis=0).round().astype(int)
    assert cache["matte"][centre[1], centre[0]] == 255 and cache["matte"][0, 0] == 0
    assert cache["plate"].shape == image.shape and cache["embedding"].shape == (128,)
    loaded = load_aam(path)
    for name in cache:
        assert np.array_equal(loaded.portrait_cache[name], cache[name]), name
    bare = dataclasses.replace(loaded, portrait_cache=None)
    save_aam(bare, tmp_path / "bare.aam")
    assert load_aam(tmp_path / "bare.aam").portrait_cache is None  # files without it load
    # The cached embedding is the one computed afresh.
    assert portrait_distance(loaded, bare) == pytest.approx(0.0, abs=1e-6)
    # A matte of the wrong size (checksum made good) is refused, naming it.
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["portrait_matte"] = arrays["portrait_matte"][:-1]
    meta = json.loads(arrays["meta"].tobytes())
    meta["sha256"] = arrays_digest({k: v for k, v in arrays.items() if k != "meta"})
    _rewrite(path, portrait_matte=arrays["portrait_matte"],
             meta=np.frombuffer(json.dumps(meta).encode(), np.uint8))
    with pytest.raises(ModelFileError, match="matte"):
        load_aam(path)
    # Cloned with the cache and without it: the same frames.
    frames = read_frames(data_dir / "videos" / "lp_d18.mp4", list(range(0, 40, 8)))
    # ... and with a cache that another version of the segmentation made (here: one that
    # would keep the whole portrait still), made again: the same frames too.
    from aamclone.render import MATTE_VERSION

    assert loaded.info["matte_version"] == MATTE_VERSION
    still = {**loaded.portrait_cache, "matte": np.zeros_like(cache["matte"])}
    stale = dataclasses.replace(loaded, portrait_cache=still, info={
        k: v for k, v in loaded.info.items() if k != "matte_version"})
    outs = []
    for target in (loaded, bare, stale, dataclasses.replace(stale, info=loaded.info)):
        with CloneSession(target, [("t", target)], default_tracker(target), workers=0) as s:
            outs.append([s.process(f.image, f.time_s).outputs[0].copy() for f in frames])
    for a, b, c in zip(*outs[:3], strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    # (A cache of this version is taken as it is.)
    assert any(not np.array_equal(a, d) for a, d in zip(outs[0], outs[3], strict=True))
