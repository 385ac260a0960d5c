"""SPEC strings: what each names, and a clear error for what is none."""

from __future__ import annotations

import pytest

from depthpose.sources.base import SourceError
from depthpose.sources.spec import SourceSpec, check_spec, parse_plugin_options, parse_spec


@pytest.mark.parametrize(
    ("spec", "kind", "target", "is_file"),
    [
        ("walk.npz", "recording", "walk.npz", True),
        ("/data/a b/walk.NPZ", "recording", "/data/a b/walk.NPZ", True),
        ("recording:/data/x.npz", "recording", "/data/x.npz", True),
        ("sim", "sim", None, False),
        ("sim:02_05", "sim", "02_05", False),
        ("realsense", "realsense", None, False),
        ("realsense:", "realsense", None, False),
        ("realsense:0123456789", "realsense", "0123456789", False),
        ("realsense:/rec/room.bag", "realsense", "/rec/room.bag", True),
        ("realsense:room.db3", "realsense", "room.db3", True),
        ("k4a", "k4a", None, False),
        ("k4a:/rec/x.mkv", "k4a", "/rec/x.mkv", True),
        ("plugin:mycamera:make_source", "plugin", "mycamera:make_source", False),
    ],
)
def test_specs_name_their_source(spec, kind, target, is_file):
    parsed = parse_spec(spec)
    assert parsed == SourceSpec(kind, target) and parsed.is_file == is_file


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("", "unknown source"),
        ("kinect", "unknown source ''?kinect'?.*a SPEC is REC.npz"),
        ("room.bag", r"realsense:room.bag"),
        ("room.mkv", r"k4a:room.mkv"),
        ("realsense:room.avi", "RealSense recordings are .bag or .db3"),
        ("k4a:room.bag", "Azure Kinect recordings are .mkv"),
        ("plugin:", "needs a MODULE:FACTORY"),
        ("recording:", "needs a file"),
    ],
)
def test_what_is_no_spec_says_what_a_spec_is(spec, words):
    with pytest.raises(SourceError, match=words):
        parse_spec(spec)


def test_check_spec_finds_a_missing_file_without_opening_anything(tmp_path):
    with pytest.raises(SourceError, match="no such file"):
        check_spec(str(tmp_path / "missing.npz"))
    with pytest.raises(SourceError, match="no such file"):
        check_spec(f"realsense:{tmp_path / 'missing.db3'}")
    assert check_spec("sim:02_05").kind == "sim"
    # Live cameras: connected? (none in CI)
    from depthpose.sources.realsense import connected_serials, import_pyrealsense2

    if not connected_serials(import_pyrealsense2()):
        with pytest.raises(SourceError, match="no RealSense camera connected"):
            check_spec("realsense")
    with pytest.raises(SourceError, match="Azure Kinect SDK and pyk4a"):
        check_spec("k4a")


def test_plugin_options_are_key_value_pairs():
    assert parse_plugin_options(["a=1", "b=x=y", "c="]) == {"a": "1", "b": "x=y", "c": ""}
    with pytest.raises(SourceError, match="KEY=VALUE"):
        parse_plugin_options(["novalue"])
