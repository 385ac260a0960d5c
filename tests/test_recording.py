"""The .npz recording format: round trips (versions 1 and 2) and one clear error per kind of bad file."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.camera import SR4000, Intrinsics
from depthpose.recording import FORMAT_VERSION, PEOPLE_KEYS, Frame, Recording, RecordingError
from depthpose.skeleton import JOINT_NAMES

SMALL = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)


def make_recording(*, n=5, background=True, joints=True, camera=SMALL) -> Recording:
    rng = np.random.default_rng(0)
    h, w = camera.shape
    return Recording(
        depth=rng.integers(0, 5000, size=(n, h, w), dtype=np.uint16),
        timestamps=np.arange(n) / 30.0 + 0.5,
        intrinsics=camera,
        background=rng.integers(0, 5000, size=(h, w), dtype=np.uint16) if background else None,
        joints=rng.normal(size=(n, 20, 3)).astype(np.float32) if joints else None,
        meta={"camera": "test", "sensor": {"name": "off"}, "motion": "none"},
    )


def with_people(rec: Recording, people: int = 2) -> Recording:
    """``rec`` with ground truth of ``people`` people, the first one's its ``joints``."""
    rng = np.random.default_rng(1)
    n = len(rec)
    joints = rng.normal(size=(n, people, 20, 3)).astype(np.float32)
    joints[:, 0] = rec.joints
    joints[2, 1, 5] = np.nan  # an unknown joint
    visible = rng.random((n, people)).astype(np.float32)
    visible[0, people - 1] = np.nan  # out of view
    return Recording(
        depth=rec.depth,
        timestamps=rec.timestamps,
        intrinsics=rec.intrinsics,
        background=rec.background,
        joints=rec.joints,
        meta=rec.meta,
        people_joints=joints,
        people_visible=visible,
        people_names=tuple(f"person {k}" for k in range(people)),
    )


def arrays_of(rec: Recording, path) -> dict:
    rec.save(path)
    with np.load(path, allow_pickle=False) as archive:
        return {k: archive[k] for k in archive.files}


def write_arrays(path, arrays) -> None:
    with open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)


@pytest.mark.parametrize("background, joints", [(True, True), (False, False), (True, False), (False, True)])
def test_round_trip_keeps_every_field(tmp_path, background, joints):
    rec = make_recording(background=background, joints=joints)
    path = rec.save(tmp_path / "rec.npz")
    assert path == tmp_path / "rec.npz" and path.is_file()
    assert not (tmp_path / "rec.npz.partial").exists()
    got = Recording.load(path)
    npt.assert_array_equal(got.depth, rec.depth)
    assert got.depth.dtype == np.uint16
    npt.assert_array_equal(got.timestamps, rec.timestamps)
    assert got.intrinsics == rec.intrinsics
    assert got.meta == rec.meta
    if background:
        npt.assert_array_equal(got.background, rec.background)
    else:
        assert got.background is None
    if joints:
        npt.assert_array_equal(got.joints, rec.joints)
        assert got.has_joints
    else:
        assert got.joints is None and not got.has_joints


def test_file_layout_is_the_documented_one(tmp_path):
    arrays = arrays_of(make_recording(), tmp_path / "rec.npz")
    assert set(arrays) == {
        "format_version",
        "depth",
        "timestamps",
        "intrinsics",
        "meta",
        "background",
        "joints",
        "joint_names",
    }
    # No ground truth per person: version 1, what readers before version 2 read.
    assert arrays["format_version"].shape == () and int(arrays["format_version"]) == 1
    assert arrays["timestamps"].dtype == np.float64 and arrays["intrinsics"].dtype == np.float64
    npt.assert_array_equal(arrays["intrinsics"], [60.0, 60.0, 31.5, 23.5])
    assert arrays["joints"].dtype == np.float32
    assert tuple(arrays["joint_names"]) == JOINT_NAMES
    assert json.loads(str(arrays["meta"]))["camera"] == "test"
    with zipfile.ZipFile(tmp_path / "rec.npz") as archive:  # compressed, not stored
        assert all(info.compress_type == zipfile.ZIP_DEFLATED for info in archive.infolist())


def test_people_round_trip_as_version_2(tmp_path):
    rec = with_people(make_recording())
    assert rec.format_version == FORMAT_VERSION == 2
    arrays = arrays_of(rec, tmp_path / "two.npz")
    assert int(arrays["format_version"]) == 2 and set(PEOPLE_KEYS) <= set(arrays)
    assert arrays["people_joints"].dtype == np.float32 and arrays["people_joints"].shape == (5, 2, 20, 3)
    assert arrays["people_visible"].dtype == np.float32 and arrays["people_names"].dtype.kind == "U"
    npt.assert_array_equal(arrays["joints"], arrays["people_joints"][:, 0])  # one-person readers: the first
    got = Recording.load(tmp_path / "two.npz")
    npt.assert_array_equal(got.people_joints, rec.people_joints)
    npt.assert_array_equal(got.people_visible, rec.people_visible)
    assert got.people_names == ("person 0", "person 1") and got.format_version == 2
    npt.assert_array_equal(got.joints, rec.joints)
    assert np.isnan(got.people_joints[2, 1, 5]).all() and np.isnan(got.people_visible[0, 1])


def test_joints_are_the_first_persons():
    rec = make_recording()
    derived = with_people(rec)
    fields = {k: getattr(derived, k) for k in ("depth", "timestamps", "intrinsics", *PEOPLE_KEYS)}
    npt.assert_array_equal(Recording(**fields).joints, rec.joints)  # taken from people_joints when not given
    with pytest.raises(RecordingError, match=r"`joints` must be the first person's, `people_joints\[:, 0\]`"):
        Recording(**fields, joints=np.zeros((5, 20, 3), np.float32))


def test_version_1_files_are_read(tmp_path):
    """A file as depthpose wrote it before people (format_version 1, no people arrays)."""
    rec = make_recording()
    arrays = arrays_of(rec, tmp_path / "rec.npz")
    write_arrays(tmp_path / "v1.npz", {**arrays, "format_version": np.array(1)})
    got = Recording.load(tmp_path / "v1.npz")
    npt.assert_array_equal(got.joints, rec.joints)
    assert got.people_joints is None and got.people_names is None and got.format_version == 1
    people = arrays_of(with_people(rec), tmp_path / "two.npz")
    write_arrays(tmp_path / "bad.npz", {**people, "format_version": np.array(1)})
    with pytest.raises(RecordingError, match="people_joints, people_visible, people_names need format version 2"):
        Recording.load(tmp_path / "bad.npz")


@pytest.mark.parametrize(
    "change, match",
    [
        ({"people_visible": None}, "people_joints, people_visible, people_names go together; got only people_joints, "),
        ({"people_joints": np.zeros((5, 2, 15, 3))}, r"`people_joints` must be \(5, P, 20, 3\)"),
        ({"people_joints": np.zeros((4, 2, 20, 3))}, r"`people_joints` must be \(5, P, 20, 3\)"),
        ({"people_joints": np.zeros((5, 0, 20, 3)), "joints": None}, r"P >= 1"),
        ({"people_joints": np.zeros((5, 2, 20, 3), np.int32)}, "float metres"),
        ({"people_visible": np.zeros((5, 3))}, r"`people_visible` must be \(5, 2\) float shares"),
        ({"people_visible": np.full((5, 2), 1.5)}, r"shares in \[0, 1\]"),
        ({"people_names": ("a",)}, "must name the 2 people, got 1 names"),
        ({"people_names": ("a", "")}, "non-empty strings"),
        ({"people_names": "ab"}, "non-empty strings"),
    ],
)
def test_constructor_rejects_bad_people(change, match):
    rec = with_people(make_recording())
    fields = {k: getattr(rec, k) for k in ("depth", "timestamps", "intrinsics", "joints", *PEOPLE_KEYS)}
    fields.update(change)
    with pytest.raises(RecordingError, match=match):
        Recording(**fields)


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("people_joints", np.zeros((5, 2, 20, 3), np.float64), "people_joints must be float32, got float64"),
        ("people_visible", np.zeros((5, 2), np.float16), "people_visible must be float32, got float16"),
        ("people_names", np.array([1, 2]), r"people_names must be \(P,\) unicode strings"),
        ("people_names", np.array("a"), r"people_names must be \(P,\) unicode strings"),
    ],
)
def test_bad_people_array(tmp_path, key, value, match):
    arrays = arrays_of(with_people(make_recording()), tmp_path / "rec.npz")
    arrays[key] = value
    write_arrays(tmp_path / "bad.npz", arrays)
    with pytest.raises(RecordingError, match=match) as info:
        Recording.load(tmp_path / "bad.npz")
    assert str(info.value).startswith(str(tmp_path / "bad.npz"))


def test_save_writes_the_exact_path(tmp_path):
    path = make_recording().save(tmp_path / "take-1.rec")
    assert path.name == "take-1.rec" and Recording.load(path).shape == SMALL.shape


def test_frames_by_index_and_iteration():
    rec = make_recording(n=4)
    assert len(rec) == 4 and rec.shape == (48, 64)
    frame = rec[2]
    assert isinstance(frame, Frame) and frame.index == 2
    assert frame.timestamp == pytest.approx(0.5 + 2 / 30)
    npt.assert_array_equal(frame.depth, rec.depth[2])
    npt.assert_array_equal(frame.joints, rec.joints[2])
    assert rec[-1].index == 3
    assert [f.index for f in rec] == [0, 1, 2, 3]
    assert make_recording(joints=False)[0].joints is None
    with pytest.raises(IndexError, match=r"frame 4 out of range: the recording has 4 frames \(0..3\)"):
        rec[4]
    with pytest.raises(IndexError):
        rec[-5]


def test_constructor_converts_lossless_dtypes():
    rec = Recording(
        depth=np.zeros((2, 48, 64), np.uint16), timestamps=[0, 1], intrinsics=SMALL, joints=np.zeros((2, 20, 3))
    )
    assert rec.timestamps.dtype == np.float64 and rec.joints.dtype == np.float32


@pytest.mark.parametrize(
    "change, match",
    [
        ({"depth": np.zeros((2, 48, 64), np.float32)}, "`depth` must be"),
        ({"depth": np.zeros((0, 48, 64), np.uint16)}, "T >= 1"),
        ({"timestamps": [0.0, 0.0]}, "`timestamps` must increase: frame 1 at 0.0 s follows 0.0 s"),
        ({"timestamps": [0.0, 1.0, 2.0]}, r"`timestamps` must be \(2,\)"),
        ({"timestamps": [0.0, np.nan]}, "finite"),
        ({"intrinsics": SR4000}, "176x144 images, the depth is 64x48"),
        ({"background": np.zeros((48, 64), np.int32)}, "`background` must be"),
        ({"joints": np.zeros((2, 15, 3))}, "`joints` must be"),
        ({"meta": {"x": object()}}, "JSON-serialisable"),
        ({"meta": {"x": float("inf")}}, "no NaN or infinity"),
    ],
)
def test_constructor_rejects_bad_fields(change, match):
    fields = dict(depth=np.zeros((2, 48, 64), np.uint16), timestamps=[0.0, 1.0], intrinsics=SMALL)
    fields.update(change)
    with pytest.raises(RecordingError, match=match):
        Recording(**fields)


def test_missing_file(tmp_path):
    with pytest.raises(RecordingError, match=f"{tmp_path / 'nope.npz'}: no such file"):
        Recording.load(tmp_path / "nope.npz")
    with pytest.raises(RecordingError, match="not a file"):
        Recording.load(tmp_path)


def test_not_an_npz(tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    with pytest.raises(RecordingError, match="notes.npz: not a recording"):
        Recording.load(text)
    npy = tmp_path / "array.npy"
    np.save(npy, np.zeros(3))
    with pytest.raises(RecordingError, match="not a recording"):
        Recording.load(npy)


def test_pickled_objects_are_refused(tmp_path):
    arrays = arrays_of(make_recording(), tmp_path / "rec.npz")
    arrays["meta"] = np.array({"a": 1}, dtype=object)
    np.savez(tmp_path / "pickled.npz", **arrays)
    with pytest.raises(RecordingError, match="pickled.npz: cannot read the archive"):
        Recording.load(tmp_path / "pickled.npz")


@pytest.mark.parametrize("key", ["format_version", "depth", "timestamps", "intrinsics", "meta"])
def test_missing_key(tmp_path, key):
    arrays = arrays_of(make_recording(), tmp_path / "rec.npz")
    del arrays[key]
    write_arrays(tmp_path / "bad.npz", arrays)
    with pytest.raises(RecordingError, match=f"bad.npz: missing {key} "):
        Recording.load(tmp_path / "bad.npz")


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("format_version", np.array(3), r"unknown format version 3 \(this depthpose reads versions 1, 2\)"),
        ("format_version", np.array(1.0), "format_version must be an integer"),
        ("depth", np.zeros((5, 48, 64), np.int32), "depth must be uint16, got int32"),
        ("depth", np.zeros((48, 64), np.uint16), r"depth must be \(T, H, W\)"),
        ("timestamps", np.arange(5, dtype=np.float32), "timestamps must be float64, got float32"),
        ("timestamps", np.array([0.0, 1.0, 0.5, 2.0, 3.0]), "timestamps` must increase: frame 2"),
        ("timestamps", np.arange(4.0), r"`timestamps` must be \(5,\)"),
        ("intrinsics", np.zeros(3), r"intrinsics must be \(4,\)"),
        ("intrinsics", np.array([-60.0, 60.0, 31.5, 23.5]), "focal lengths must be positive"),
        ("background", np.zeros((48, 63), np.uint16), "`background` must be"),
        ("joints", np.zeros((5, 20, 3), np.float64), "joints must be float32"),
        ("joints", np.zeros((5, 20, 2), np.float32), "`joints` must be"),
        ("joint_names", np.array(list(JOINT_NAMES[::-1])), "joint_names must be depthpose.skeleton.JOINT_NAMES"),
        ("meta", np.array("{not json"), "meta is not valid JSON"),
        ("meta", np.array("[1, 2]"), "meta must be a JSON object"),
    ],
)
def test_bad_array(tmp_path, key, value, match):
    arrays = arrays_of(make_recording(), tmp_path / "rec.npz")
    arrays[key] = value
    write_arrays(tmp_path / "bad.npz", arrays)
    with pytest.raises(RecordingError, match=match) as info:
        Recording.load(tmp_path / "bad.npz")
    assert str(info.value).startswith(str(tmp_path / "bad.npz"))


def test_joints_without_names(tmp_path):
    arrays = arrays_of(make_recording(), tmp_path / "rec.npz")
    del arrays["joint_names"]
    write_arrays(tmp_path / "bad.npz", arrays)
    with pytest.raises(RecordingError, match="joints and joint_names go together"):
        Recording.load(tmp_path / "bad.npz")


def test_unwritable_destination(tmp_path):
    with pytest.raises(RecordingError, match="cannot write"):
        make_recording().save(tmp_path / "no-such-dir" / "rec.npz")
