"""``CloneSettings``: every option of a session named, defaulted and checked once, and handed to
the mapping, the session, the command line and the batch's records by that one definition."""

from __future__ import annotations

import dataclasses
import inspect
import json

import pytest

from aamclone.cli import main
from aamclone.clone import Mapping
from aamclone.session import CloneSession, CloneSettings


def test_mapping_options_are_mapping_between_s_keywords_with_its_defaults():
    """The session side names the mapping's options only through ``mapping_options`` (the
    field names), and their defaults are the mapping's own."""
    between = inspect.signature(Mapping.between).parameters
    options = CloneSettings().mapping_options()
    assert set(options) <= set(Mapping.OPTIONS)
    assert set(options) == set(between) - {"cls", "source", "target", "reference"}
    for name, value in options.items():
        assert value == between[name].default, name
    assert CloneSession.OPTIONS == (*CloneSettings.names(live=True), "active")
    assert set(CloneSettings.names(live=True)) == {*options, "head_motion"}


def test_values_are_normalised():
    s = CloneSettings(k=0, head_motion=None, gain=2, region_gains={}, ellipsoid=1,
                      residual_weight="0.5")
    assert s.k is None and s.head_motion == 0.0 and s.region_gains is None
    assert s.gain == 2.0 and isinstance(s.gain, float) and s.ellipsoid is True
    assert s.residual_weight == 0.5
    assert CloneSettings(k=-1).k is None  # at or below 0: no clamping (the CLI's --clamp 0)
    gains = {"mouth": 1}
    s = CloneSettings(region_gains=gains)
    gains["mouth"] = 9  # the settings hold their own copy
    assert s.region_gains == {"mouth": 1.0}
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.gain = 2.0
    same = CloneSettings(region_gains={"eyes": 1.0, "mouth": 1.0})
    assert same == CloneSettings(region_gains={"mouth": 1, "eyes": 1})
    assert hash(same) == hash(CloneSettings(region_gains={"mouth": 1, "eyes": 1}))


@pytest.mark.parametrize(("changes", "message"), [
    ({"method": "magic"}, "method must be one of substitute, map, map-residual, got 'magic'"),
    ({"gain": -1}, "gain must be in [0, 5], got -1"),
    ({"gain": "lots"}, "gain must be a number, got 'lots'"),
    ({"appearance_gain": 6.0}, "appearance_gain must be in [0, 5], got 6.0"),
    ({"residual_weight": 1.5}, "residual_weight must be in [0, 1], got 1.5"),
    ({"appearance_residual": -0.1}, "appearance_residual must be in [0, 1], got -0.1"),
    ({"head_motion": 2}, "head_motion must be in [0, 1], got 2"),
    ({"region_gains": {"mouth": 7}}, "region_gains['mouth'] must be in [0, 5], got 7"),
    ({"region_gains": {"ears": 1.0}}, "region_gains: unknown region 'ears'"),
    ({"region_gains": 3}, "region_gains must be a dict"),
    ({"ellipsoid": "no"}, "ellipsoid must be True or False, got 'no'"),
    ({"renderer": "oil"}, "renderer must be one of texture, aam, got 'oil'"),
    ({"background": "blur"}, "background must be one of still, warp, got 'blur'"),
    ({"appearance_detail": -1}, "appearance_detail must be at least 0, got -1"),
    ({"pose_smoothing": 0}, "pose_smoothing must be above 0 (or None), got 0"),
    ({"method": None}, "method must be given, got None"),
    ({"colour": 1}, "unknown settings: colour"),
])
def test_a_bad_value_is_refused_naming_the_option(changes, message):
    with pytest.raises(ValueError) as caught:
        CloneSettings().replace(**changes)
    assert str(caught.value).startswith(message)
    if "colour" not in changes:
        with pytest.raises(ValueError):
            CloneSettings(**changes)


def test_replace_and_the_dict_round_trip():
    s = CloneSettings(method="map", region_gains={"mouth": 1.5}, k=None)
    t = s.replace(gain=1.5)
    assert (t.method, t.gain, s.gain) == ("map", 1.5, 1.0)
    doc = json.loads(json.dumps(t.as_dict()))
    assert list(doc) == list(CloneSettings.names())
    assert CloneSettings.from_dict(doc) == t
    assert CloneSettings.from_dict({"gain": 0.5}) == CloneSettings(gain=0.5)


def test_a_session_takes_only_settings():
    """The options travel as one object: a method given where the settings go is refused."""
    with pytest.raises(TypeError, match="settings must be a CloneSettings"):
        CloneSession(None, [], None, "map")
    with pytest.raises(TypeError):
        CloneSession(None, [], None, gain=1.5)


def test_command_line_refuses_a_setting_out_of_range(capsys, tmp_path):
    """A flag out of its setting's range is one line and status 1, before anything loads."""
    argv = ["clone", str(tmp_path / "none.mp4"), "--target", str(tmp_path / "t.aam"), "-o",
            str(tmp_path / "out.mp4")]
    assert main([*argv, "--gain", "7"]) == 1
    assert "gain must be in [0, 5], got 7.0" in capsys.readouterr().err
    assert main([*argv, "--residual-weight", "2"]) == 1
    assert "residual_weight must be in [0, 1]" in capsys.readouterr().err
