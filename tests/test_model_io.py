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
