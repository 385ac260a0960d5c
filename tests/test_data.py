"""The reference data: manifest, data directory choice, `depthpose data check|fetch`.

Downloads go to a real HTTP server on 127.0.0.1 (an ephemeral port) serving the data
directory itself, a damaged copy of part of it (in tmp), or nothing.  Tests that fetch
"everything" use a manifest cut to a few files per group (``small_manifest``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import os
import re
import shutil
import stat
import threading
from collections import Counter
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from depthpose import data, paths
from depthpose.cli import main

FAST = data.FetchOptions(timeout_s=5.0, attempts=2, backoff_s=0.0)


class _Handler(SimpleHTTPRequestHandler):
    """Serves a directory; counts requests; may answer 503 to the first tries or stall."""

    def __init__(self, *args, server_state, **kwargs):
        self.state = server_state
        super().__init__(*args, **kwargs)

    def do_GET(self):  # noqa: N802 - http.server's naming
        with self.state["lock"]:
            self.state["requests"][self.path] += 1
            count = self.state["requests"][self.path]
        if count <= self.state["fail_first"]:
            self.send_error(503, "try again")
            return
        if self.state["stall"] is not None:
            self.state["stall"].wait(10.0)
            return
        super().do_GET()

    def log_message(self, format, *args):  # quiet
        pass


@contextlib.contextmanager
def serve(directory: Path, *, fail_first: int = 0, stall: threading.Event | None = None) -> Iterator[tuple[str, dict]]:
    """An HTTP server on 127.0.0.1 serving `directory`; yields (base URL, state)."""
    state = {"requests": Counter(), "lock": threading.Lock(), "fail_first": fail_first, "stall": stall}
    handler = functools.partial(_Handler, directory=str(directory), server_state=state)
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", state
    finally:
        if stall is not None:
            stall.set()
        server.shutdown()
        server.server_close()
        thread.join(timeout=5.0)


def group_files(name: str) -> tuple[data.DataFile, ...]:
    return data.select_groups([name])[0].files


def link_groups(source: Path, dest: Path, names: list[str]) -> None:
    """Make `dest` a data directory holding `names`' files as symlinks into `source`."""
    for name in names:
        for file in group_files(name):
            target = dest / file.path
            target.parent.mkdir(parents=True, exist_ok=True)
            target.symlink_to(source / file.path)


def leftovers(root: Path) -> list[Path]:
    return [p for p in root.rglob("*.part")]


@pytest.fixture
def small_manifest(monkeypatch) -> tuple[data.DataGroup, ...]:
    """The manifest with each group cut to its first 3 files (every group kept)."""
    groups = tuple(dataclasses.replace(g, files=g.files[:3]) for g in data.manifest())
    monkeypatch.setattr(data, "manifest", lambda: groups)
    return groups


# An origin URL is pinned when it names a commit or a fixed, versioned document.
_COMMIT_URL = re.compile(r"https://raw\.githubusercontent\.com/[\w.-]+/[\w.-]+/[0-9a-f]{40}/\S+")
_FIXED_URLS = (
    re.compile(r"http://mocap\.cs\.cmu\.edu/subjects/\d\d/\d\d(_\d\d)?\.(asf|amc)"),
    re.compile(r"https://creativecommons\.org/publicdomain/zero/1\.0/legalcode\.txt"),
)


# ------------------------------------------------------------------------- manifest


def test_manifest_groups_and_entries():
    groups = {g.name: g for g in data.manifest()}
    assert {n: g.required for n, g in groups.items()} == {
        "body": True,
        "mocap": True,
        "mocap-bvh": True,
        "kinect": False,
        "utd-mhad": False,
        "pcl-people": False,
        "azure-kinect": False,
    }
    files = [f for g in groups.values() for f in g.files]
    assert len({f.path for f in files}) == len(files) == 10 + 31 + 70 + 13 + 431 + 2 + 2
    assert len(groups["mocap"].files) == 3 + 28
    assert sum(f.path.endswith(".amc") for f in groups["mocap"].files) == 28
    assert sum(f.path.startswith("skeltrack-kinect/depth-data-") for f in files) == 12
    bvh = [f.path for f in groups["mocap-bvh"].files]
    assert len(bvh) == 70 and all(re.fullmatch(r"cmu-bvh/(0[5-9])/\1_\d\d\.bvh", p) for p in bvh)
    assert {p.split("/")[1] for p in bvh} == {"05", "06", "07", "08", "09"}
    utd = [f.path for f in groups["utd-mhad"].files]
    depth = {p for p in utd if re.fullmatch(r"utd-mhad/Depth/a\d+_s[12]_t[1-4]_depth\.mat", p)}
    skeleton = {p for p in utd if re.fullmatch(r"utd-mhad/Skeleton/a\d+_s[12]_t[1-4]_skeleton\.mat", p)}
    assert len(depth) == len(skeleton) == 215
    assert {p.replace("_depth", "_skeleton").replace("Depth/", "Skeleton/") for p in depth} == skeleton
    assert set(utd) - depth - skeleton == {"utd-mhad/Skeleton_joint_order.txt"}
    for f in files:
        assert re.fullmatch(r"[0-9a-f]{64}", f.sha256), f.path
        assert f.size > 0 and not f.path.startswith("/") and ".." not in f.path
        assert f.urls and all(u.startswith(("https://", "http://")) for u in f.urls), f.path
    # every depth frame is one 640x480 uint16 image
    assert {f.size for f in files if "depth-data-" in f.path} == {640 * 480 * 2}


def test_manifest_matches_the_data_directory(data_dir):
    report = data.check_data_dir(data_dir)
    assert [(g.group.name, g.problems) for g in report.groups] == [(name, ()) for name in data.group_names()]
    on_disk = {p.relative_to(data_dir).as_posix() for p in data_dir.rglob("*") if p.is_file() and p.name != "README.md"}
    assert on_disk == {f.path for g in data.manifest() for f in g.files}


def test_every_origin_is_pinned():
    """No origin follows a branch (master, main, HEAD): an upstream change can't alter a fetch."""
    for group in data.manifest():
        for file in group.files:
            for url in file.urls:
                assert _COMMIT_URL.fullmatch(url) or any(rule.fullmatch(url) for rule in _FIXED_URLS), (file.path, url)
                assert not re.search(r"/(master|main|HEAD)/", url), (file.path, url)
    cc0 = next(f for f in data.select_groups(["body"])[0].files if f.path.endswith("CC0.txt"))
    assert cc0.urls[1].endswith("/makehuman-assets/8cf9645b975a98eea056b140df11a1d278da0d10/LICENSE.txt")


def test_unknown_group_is_named():
    with pytest.raises(
        ValueError,
        match="unknown data group.*nosuch.*body, mocap, mocap-bvh, kinect, utd-mhad, pcl-people, azure-kinect",
    ):
        data.select_groups(["body", "nosuch"])


def test_describe_files_makes_manifest_entries(tmp_path):
    (tmp_path / "set" / "sub").mkdir(parents=True)
    (tmp_path / "set" / "b.txt").write_bytes(b"bee")
    (tmp_path / "set" / "sub" / "a.txt").write_bytes(b"")
    (tmp_path / "set" / ".hidden").write_bytes(b"x")
    (tmp_path / "set" / "sub" / ".x.part").write_bytes(b"x")
    entries = data.describe_files(tmp_path, "set", lambda name: [f"https://example.org/{name}"])
    assert entries == [
        {
            "path": "set/b.txt",
            "size": 3,
            "sha256": hashlib.sha256(b"bee").hexdigest(),
            "urls": ["https://example.org/b.txt"],
        },
        {
            "path": "set/sub/a.txt",
            "size": 0,
            "sha256": hashlib.sha256(b"").hexdigest(),
            "urls": ["https://example.org/sub/a.txt"],
        },
    ]
    with pytest.raises(FileNotFoundError, match="no directory .*nosuch"):
        data.describe_files(tmp_path, "nosuch", lambda name: [])


def test_describe_files_reproduces_a_manifest_group(data_dir):
    group = data.select_groups(["mocap-bvh"])[0]
    origin = group.files[0].urls[0].removesuffix("/data/05/05_01.bvh")
    entries = data.describe_files(data_dir, "cmu-bvh", lambda name: [f"{origin}/data/{name}"])
    assert entries == [{"path": f.path, "size": f.size, "sha256": f.sha256, "urls": list(f.urls)} for f in group.files]


# ------------------------------------------------------------------------- data directory


def test_explicit_directory_wins_even_when_absent(tmp_path, monkeypatch):
    monkeypatch.setenv("DEPTHPOSE_DATA", str(tmp_path / "env"))
    assert paths.choose_data_dir(tmp_path / "given") == ("--data", tmp_path / "given")
    assert paths.choose_data_dir() == ("DEPTHPOSE_DATA", tmp_path / "env")


@pytest.mark.parametrize("beside_exists", [True, False])
def test_beside_repository_then_user_directory(tmp_path, monkeypatch, beside_exists):
    repo = tmp_path / "checkout"
    repo.mkdir()
    (repo / "pyproject.toml").touch()
    beside = tmp_path / "shared" / "data"
    if beside_exists:
        beside.mkdir(parents=True)
    monkeypatch.setattr(paths, "_REPO_ROOT", repo)
    monkeypatch.delenv("DEPTHPOSE_DATA", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    user = tmp_path / "xdg" / "depthpose"
    assert [p for _, p in paths.data_dir_candidates()] == [beside, user]
    expected = ("beside the repository", beside) if beside_exists else ("user data directory", user)
    assert paths.choose_data_dir() == expected
    user.mkdir(parents=True)
    assert paths.choose_data_dir()[1] == (beside if beside_exists else user)


# ------------------------------------------------------------------------- check


def test_check_missing_directory_exits_1_naming_files(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    assert main(["data", "check", "--data", str(missing)]) == 1
    out, err = capsys.readouterr()
    assert f"data directory: {missing}" in out and "given with --data" in out
    assert "body model [body, required]: 0/10 files ok" in out
    assert "BVH motion capture [mocap-bvh, required]: 0/70 files ok" in out
    assert "real Kinect frames [kinect, optional]: 0/13 files ok" in out
    assert "[utd-mhad, optional]: 0/431 files ok" in out
    assert "    missing: all 70 files under cmu-bvh/\n" in out
    assert err.startswith(
        "depthpose: error: the body model, motion capture and BVH motion "
        f"capture data in {missing} is incomplete; missing or damaged: "
        "111 files (see above)"
    )
    assert "utd-mhad" not in err and "skeltrack-kinect" not in err
    assert "depthpose data fetch" in err


def test_check_names_the_files_when_few_are_missing(data_dir, tmp_path, capsys):
    link_groups(data_dir, tmp_path, ["body", "mocap", "mocap-bvh"])
    (tmp_path / "makehuman" / "weights.cmu_mb.json").unlink()
    assert main(["data", "check", "--data", str(tmp_path)]) == 1
    out, err = capsys.readouterr()
    assert "body model [body, required]: 9/10 files ok" in out
    assert "    missing: makehuman/weights.cmu_mb.json\n" in out
    assert err.startswith(
        f"depthpose: error: the body model data in {tmp_path} is incomplete; "
        "missing or damaged: makehuman/weights.cmu_mb.json. Run"
    )


def test_check_passes_without_optional_group(data_dir, tmp_path, capsys):
    link_groups(data_dir, tmp_path, ["body", "mocap", "mocap-bvh", "pcl-people", "azure-kinect"])
    assert main(["--data", str(tmp_path), "data", "check"]) == 0
    out, _ = capsys.readouterr()
    assert "motion capture [mocap, required]: 31/31 files ok" in out
    assert "BVH motion capture [mocap-bvh, required]: 70/70 files ok" in out
    assert "real Kinect frames [kinect, optional]: 0/13 files ok" in out
    assert "[pcl-people, optional]: 2/2 files ok" in out
    assert (
        "optional data incomplete (kinect, utd-mhad): what uses it will be skipped; "
        "`depthpose data fetch --only kinect --only utd-mhad` gets it"
    ) in out
    assert out.rstrip().endswith("data ok")


@pytest.mark.parametrize(
    "group, victim, code",
    [
        ("mocap-bvh", "cmu-bvh/07/07_05.bvh", 1),
        ("utd-mhad", "utd-mhad/Skeleton/a27_s2_t4_skeleton.mat", 0),
    ],
)
def test_check_fails_only_for_a_missing_required_file(data_dir, tmp_path, capsys, group, victim, code):
    """A BVH clip is required (the default pose database uses them); UTD-MHAD is optional."""
    link_groups(data_dir, tmp_path, list(data.group_names()))
    (tmp_path / victim).unlink()
    assert main(["data", "check", "--data", str(tmp_path)]) == code
    out, err = capsys.readouterr()
    n = len(group_files(group))
    assert f"[{group}, {'required' if code else 'optional'}]: {n - 1}/{n} files ok" in out
    assert f"    missing: {victim}\n" in out
    if code:
        assert err.startswith("depthpose: error: the BVH motion capture data in ")
        assert victim in err and "data ok" not in out
    else:
        assert not err and f"optional data incomplete ({group})" in out
        assert out.rstrip().endswith("data ok")


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_check_finds_damaged_required_file(data_dir, tmp_path, capsys, damage):
    link_groups(data_dir, tmp_path, ["body", "mocap", "mocap-bvh"])
    victim = tmp_path / "makehuman" / "rig.cmu_mb.json"
    content = bytearray(victim.read_bytes())
    victim.unlink()
    if damage == "flip":
        content[100] ^= 0x01
    else:
        del content[-1]
    victim.write_bytes(content)
    assert main(["data", "check", "--data", str(tmp_path)]) == 1
    out, err = capsys.readouterr()
    state = "checksum mismatch" if damage == "flip" else "wrong size"
    assert f"    {state}: makehuman/rig.cmu_mb.json" in out
    if damage == "flip":
        assert hashlib.sha256(content).hexdigest() in out
    assert "makehuman/rig.cmu_mb.json" in err and "makehuman/base.obj" not in err


# ------------------------------------------------------------------------- fetch


def test_fetch_from_mirror_then_check_passes(data_dir, tmp_path, capsys, small_manifest):
    dest = tmp_path / "fetched"
    n = sum(len(g.files) for g in small_manifest)
    with serve(data_dir) as (url, state):
        assert main(["data", "fetch", "--mirror", url, "--dest", str(dest)]) == 0
        out, _ = capsys.readouterr()
        assert f"downloaded {n} files" in out
        assert sum(state["requests"].values()) == n
        # a second fetch finds everything present and valid and asks for nothing
        assert main(["data", "fetch", "--mirror", url + "/", "--dest", str(dest)]) == 0
        assert f"downloaded 0 files (0.0 MB), {n} already present and valid" in capsys.readouterr()[0]
        assert sum(state["requests"].values()) == n
    assert main(["data", "check", "--data", str(dest)]) == 0
    assert capsys.readouterr()[0].rstrip().endswith("data ok")
    assert not leftovers(dest)
    umask = os.umask(0o022)
    os.umask(umask)
    # an ordinary file's mode (0666 less the umask), not a private temporary file's 0600
    assert stat.S_IMODE((dest / "makehuman" / "base.obj").stat().st_mode) == 0o666 & ~umask


def test_fetch_gets_the_new_groups(data_dir, tmp_path, capsys, small_manifest):
    dest = tmp_path / "dest"
    with serve(data_dir) as (url, state):
        assert (
            main(
                [
                    "data",
                    "fetch",
                    "--only",
                    "mocap-bvh",
                    "--only",
                    "utd-mhad",
                    "--mirror",
                    url,
                    "--dest",
                    str(dest),
                    "--no-progress",
                ]
            )
            == 0
        )
    assert "downloaded 6 files" in capsys.readouterr()[0]
    assert sorted(state["requests"]) == sorted(
        "/" + f.path for g in small_manifest if g.name in ("mocap-bvh", "utd-mhad") for f in g.files
    )
    report = data.check_data_dir(dest, groups=["mocap-bvh", "utd-mhad"])
    assert all(g.complete for g in report.groups)
    assert (dest / "cmu-bvh" / "05" / "05_01.bvh").read_bytes().startswith(b"HIERARCHY\nROOT Hips")
    assert (dest / "utd-mhad" / "Depth" / "a10_s1_t1_depth.mat").read_bytes().startswith(b"MATLAB")


def test_fetch_replaces_a_damaged_file_and_keeps_valid_ones(data_dir, tmp_path):
    with serve(data_dir) as (url, state):
        data.fetch(tmp_path, groups=["body"], mirror=url, options=FAST)
        victim = tmp_path / "makehuman" / "proxy741.proxy"
        victim.write_bytes(victim.read_bytes()[:-10])
        report = data.fetch(tmp_path, groups=["body"], mirror=url, options=FAST)
    assert [f.path for f in report.downloaded] == ["makehuman/proxy741.proxy"]
    assert len(report.skipped) == 9 and report.ok
    assert state["requests"]["/makehuman/proxy741.proxy"] == 2
    assert data.check_data_dir(tmp_path, groups=["body"]).usable


def test_fetch_corrupted_file_reports_both_digests_and_writes_nothing(data_dir, tmp_path, capsys):
    served = tmp_path / "served"
    for file in group_files("body"):
        (served / file.path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(data_dir / file.path, served / file.path)
    corrupt = served / "makehuman" / "rig.cmu_mb.json"
    content = bytearray(corrupt.read_bytes())
    content[len(content) // 2] ^= 0x20
    corrupt.write_bytes(content)
    expected = next(f.sha256 for f in group_files("body") if f.path.endswith("rig.cmu_mb.json"))
    dest = tmp_path / "dest"
    with serve(served) as (url, _):
        assert main(["data", "fetch", "--only", "body", "--mirror", url, "--dest", str(dest)]) == 1
    out, err = capsys.readouterr()
    assert "downloaded 9 files" in out
    assert "1 file(s) could not be fetched" in err
    assert "makehuman/rig.cmu_mb.json: checksum mismatch" in err
    assert hashlib.sha256(content).hexdigest() in err and expected in err
    assert not (dest / "makehuman" / "rig.cmu_mb.json").exists()
    assert not leftovers(dest)
    assert (dest / "makehuman" / "base.obj").stat().st_size == 1749303


def test_download_file_raises_checksum_error(data_dir, tmp_path):
    file = next(f for f in group_files("kinect") if f.path.endswith("COPYING"))
    served = tmp_path / "served" / file.path
    served.parent.mkdir(parents=True)
    served.write_bytes(b"x" * file.size)
    with serve(tmp_path / "served") as (url, _):
        with pytest.raises(data.ChecksumError, match=f"{file.path}: checksum mismatch .*expected {file.sha256}"):
            data.download_file(file, tmp_path / "dest", urls=data.file_urls(file, mirror=url), options=FAST)
    assert not any((tmp_path / "dest").rglob("*.*"))


def test_fetch_404_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    dest = tmp_path / "dest"
    with serve(tmp_path / "empty") as (url, state):
        assert main(["data", "fetch", "--only", "kinect", "--mirror", url, "--dest", str(dest), "--attempts", "3"]) == 1
        assert set(state["requests"].values()) == {1}  # a 404 is not retried
    _, err = capsys.readouterr()
    assert "13 file(s) could not be fetched" in err
    assert (f"could not fetch skeltrack-kinect/COPYING:\n  {url}/skeltrack-kinect/COPYING: HTTP 404") in err
    assert not [p for p in dest.rglob("*") if p.is_file()]


def test_fetch_retries_transient_http_errors(data_dir, tmp_path):
    with serve(data_dir, fail_first=1) as (url, state):
        report = data.fetch(tmp_path / "a", groups=["kinect"], mirror=url, options=FAST)
        assert report.ok and len(report.downloaded) == 13
        assert set(state["requests"].values()) == {2}
    with serve(data_dir, fail_first=1) as (url, _):
        once = data.FetchOptions(timeout_s=5.0, attempts=1, backoff_s=0.0)
        report = data.fetch(tmp_path / "b", groups=["kinect"], mirror=url, options=once)
    assert len(report.failed) == 13
    assert "HTTP 503" in report.failed[0][1] and "attempt 1/1" in report.failed[0][1]


def test_fetch_times_out(tmp_path):
    file = group_files("kinect")[0]
    with serve(tmp_path, stall=threading.Event()) as (url, _):
        options = data.FetchOptions(timeout_s=0.2, attempts=1, backoff_s=0.0)
        with pytest.raises(data.FetchError, match=f"(?s)could not fetch {file.path}:.*timed out after 0.2 s"):
            data.download_file(file, tmp_path / "dest", urls=data.file_urls(file, mirror=url), options=options)
    assert not leftovers(tmp_path / "dest")


def test_fetch_tries_the_next_origin(data_dir, tmp_path):
    file = group_files("mocap")[0]
    (tmp_path / "empty").mkdir()
    with serve(tmp_path / "empty") as (bad, _), serve(data_dir) as (good, _):
        urls = (f"{bad}/{file.path}", f"{good}/{file.path}")
        path = data.download_file(file, tmp_path / "dest", urls=urls, options=FAST)
    assert data.sha256_file(path) == file.sha256


def test_fetch_defaults_to_the_user_data_directory(data_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DEPTHPOSE_DATA", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    with serve(data_dir) as (url, _):
        assert main(["data", "fetch", "--only", "kinect", "--mirror", url]) == 0
    assert f"into {tmp_path / 'depthpose'}" in capsys.readouterr()[0]
    assert data.check_data_dir(tmp_path / "depthpose", groups=["kinect"]).groups[0].complete


@pytest.mark.parametrize("field, value", [("timeout_s", 0.0), ("attempts", 0), ("backoff_s", -1.0)])
def test_fetch_options_are_validated(field, value):
    with pytest.raises(ValueError, match=f"`{field}` must be"):
        data.FetchOptions(**{field: value})
