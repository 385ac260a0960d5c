"""The reference data depthpose reads: what it is, whether a directory holds it, how to fetch it.

The manifest (``data_manifest.json``, shipped in the package) lists every file with its
size, SHA-256 digest and public origin URLs (each pinned to a fixed commit or file), in
groups:

================  ========  ====================================================
group             required  what
================  ========  ====================================================
``body``          yes       MakeHuman CC0 base mesh, proxies, CMU rig and skin weights
``mocap``         yes       CMU Graphics Lab ASF skeletons and AMC clips (subjects 1-3)
``mocap-bvh``     yes       CMU Graphics Lab clips as BVH (subjects 5-9, 70 clips)
``kinect``        no        12 real Kinect v1 depth frames (Skeltrack test resources)
``utd-mhad``      no        UTD-MHAD Kinect v1 depth and SDK skeletons (subjects 1-2)
``pcl-people``    no        one real Kinect frame of five people (PCL test data)
``azure-kinect``  no        a short Azure Kinect recording (pyk4a test asset)
================  ========  ====================================================

:func:`check_data_dir` tells which files of a directory are present and intact;
:func:`fetch` downloads the missing ones, each to a temporary file that is verified and
then renamed into place, so a directory never holds a partial or corrupt file under its
final name.  :func:`describe_files` makes manifest entries from a directory (for
maintainers adding data).  Where the data directory is looked for is
:mod:`depthpose.paths`' business.
"""

from __future__ import annotations

import enum
import hashlib
import http.client
import json
import logging
import os
import secrets
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path

from tqdm import tqdm

from depthpose import __version__

log = logging.getLogger(__name__)

MANIFEST_SCHEMA = 1


@dataclass(frozen=True, slots=True)
class DataFile:
    """One file of the reference data."""

    path: str  # relative to the data directory, '/'-separated
    size: int  # bytes
    sha256: str  # hex digest
    urls: tuple[str, ...]  # public origins, tried in order
    group: str


@dataclass(frozen=True, slots=True)
class DataGroup:
    """Files that serve one purpose; a required group must be complete to run at all."""

    name: str
    title: str
    required: bool
    what: str
    licence: str
    files: tuple[DataFile, ...]


@cache
def manifest() -> tuple[DataGroup, ...]:
    """The groups of the reference data, in the manifest's order."""
    raw = json.loads(resources.files("depthpose").joinpath("data_manifest.json").read_text("utf-8"))
    if raw.get("schema") != MANIFEST_SCHEMA:
        raise RuntimeError(f"data manifest has schema {raw.get('schema')!r}, expected {MANIFEST_SCHEMA}")
    return tuple(
        DataGroup(
            name=g["name"],
            title=g["title"],
            required=g["required"],
            what=g["what"],
            licence=g["licence"],
            files=tuple(
                DataFile(path=f["path"], size=f["size"], sha256=f["sha256"], urls=tuple(f["urls"]), group=g["name"])
                for f in g["files"]
            ),
        )
        for g in raw["groups"]
    )


def group_names() -> tuple[str, ...]:
    return tuple(g.name for g in manifest())


def select_groups(names: Iterable[str] | None = None) -> tuple[DataGroup, ...]:
    """The manifest's groups named in `names` (all of them when None), in manifest order."""
    groups = manifest()
    if names is None:
        return groups
    wanted = set(names)
    unknown = wanted - set(group_names())
    if unknown:
        raise ValueError(f"unknown data group(s) {', '.join(sorted(unknown))}; choose from {', '.join(group_names())}")
    return tuple(g for g in groups if g.name in wanted)


# --------------------------------------------------------------------------- check


class FileState(enum.Enum):
    OK = "ok"
    MISSING = "missing"
    WRONG_SIZE = "wrong size"
    WRONG_CHECKSUM = "checksum mismatch"


@dataclass(frozen=True, slots=True)
class FileStatus:
    file: DataFile
    state: FileState
    detail: str = ""  # e.g. the size or digest found


@dataclass(frozen=True, slots=True)
class GroupStatus:
    group: DataGroup
    files: tuple[FileStatus, ...]

    @property
    def complete(self) -> bool:
        return all(f.state is FileState.OK for f in self.files)

    @property
    def problems(self) -> tuple[FileStatus, ...]:
        return tuple(f for f in self.files if f.state is not FileState.OK)


@dataclass(frozen=True, slots=True)
class DataReport:
    """What :func:`check_data_dir` found in one directory."""

    root: Path
    groups: tuple[GroupStatus, ...]

    @property
    def usable(self) -> bool:
        """Every required group is complete (optional ones may be missing)."""
        return all(g.complete for g in self.groups if g.group.required)

    def missing_required(self) -> tuple[FileStatus, ...]:
        return tuple(f for g in self.groups if g.group.required for f in g.problems)


def sha256_file(path: str | os.PathLike, *, chunk_size: int = 1 << 20) -> str:
    """Hex SHA-256 digest of a file, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(chunk_size):
            digest.update(chunk)
    return digest.hexdigest()


def check_file(root: str | os.PathLike, file: DataFile, *, verify: bool = True) -> FileStatus:
    """Whether `file` is present in `root` with the manifest's size (and digest if `verify`)."""
    path = Path(root) / file.path
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return FileStatus(file, FileState.MISSING)
    if not path.is_file():
        return FileStatus(file, FileState.MISSING, "not a regular file")
    if size != file.size:
        return FileStatus(file, FileState.WRONG_SIZE, f"{size} bytes, expected {file.size}")
    if verify:
        digest = sha256_file(path)
        if digest != file.sha256:
            return FileStatus(file, FileState.WRONG_CHECKSUM, f"sha256 {digest}, expected {file.sha256}")
    return FileStatus(file, FileState.OK)


def check_data_dir(root: str | os.PathLike, *, groups: Iterable[str] | None = None, verify: bool = True) -> DataReport:
    """Check every manifest file of `groups` (all by default) in the directory `root`.

    With ``verify`` (the default) each present file is hashed, on one thread per CPU
    (hashlib releases the GIL): the whole data set (150 MB) takes about 0.5 s on two
    idle cores, so there is little reason to skip it.
    """
    root = Path(root)
    selected = select_groups(groups)
    files = [f for g in selected for f in g.files]
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        found = dict(zip(files, pool.map(lambda f: check_file(root, f, verify=verify), files)))
    return DataReport(root, tuple(GroupStatus(g, tuple(found[f] for f in g.files)) for g in selected))


def describe_files(root: str | os.PathLike, folder: str, urls: Callable[[str], Sequence[str]]) -> list[dict]:
    """Manifest ``files`` entries for every file under ``root/folder``, sorted by path.

    ``urls(name)`` gives a file's origins from its path relative to `folder`; hidden
    files (a name starting with ".") are left out.  For maintainers adding data.
    """
    base = Path(root) / folder
    if not base.is_dir():
        raise FileNotFoundError(f"no directory {base}")
    paths = sorted(
        p
        for p in base.rglob("*")
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(base).parts)
    )
    return [
        {
            "path": p.relative_to(root).as_posix(),
            "size": p.stat().st_size,
            "sha256": sha256_file(p),
            "urls": list(urls(p.relative_to(base).as_posix())),
        }
        for p in paths
    ]


# --------------------------------------------------------------------------- fetch


@dataclass(frozen=True, slots=True)
class FetchOptions:
    """How :func:`fetch` talks to the network."""

    timeout_s: float = 30.0  # per connection attempt and per read that stalls
    attempts: int = 3  # per URL, for transient failures (timeouts, HTTP 5xx/429)
    backoff_s: float = 1.0  # wait before retry k is backoff_s * 2**(k-1)
    chunk_size: int = 1 << 16  # bytes read per call while streaming
    user_agent: str = f"depthpose/{__version__} (data fetch; python-urllib)"

    def __post_init__(self) -> None:
        if not self.timeout_s > 0:
            raise ValueError(f"`timeout_s` must be positive, got {self.timeout_s!r}")
        if self.attempts < 1:
            raise ValueError(f"`attempts` must be at least 1, got {self.attempts!r}")
        if self.backoff_s < 0:
            raise ValueError(f"`backoff_s` must be >= 0, got {self.backoff_s!r}")
        if self.chunk_size < 1:
            raise ValueError(f"`chunk_size` must be at least 1, got {self.chunk_size!r}")


class FetchError(Exception):
    """A file could not be fetched from any of its URLs (the message names the file)."""


class ChecksumError(FetchError):
    """Downloaded bytes do not match the manifest; nothing was written."""


class _TransientError(Exception):
    """A failure worth retrying on the same URL."""


@dataclass(slots=True)
class FetchReport:
    dest: Path
    downloaded: list[DataFile] = field(default_factory=list)
    skipped: list[DataFile] = field(default_factory=list)  # already present and valid
    failed: list[tuple[DataFile, str]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed


def file_urls(file: DataFile, *, mirror: str | None = None) -> tuple[str, ...]:
    """Where to download `file` from: ``mirror/<path>`` if a mirror is given, else its origins."""
    if mirror is None:
        return file.urls
    return (mirror.rstrip("/") + "/" + urllib.parse.quote(file.path),)


def fetch(
    dest: str | os.PathLike,
    *,
    groups: Iterable[str] | None = None,
    mirror: str | None = None,
    options: FetchOptions = FetchOptions(),
    progress: bool | None = None,
) -> FetchReport:
    """Download the manifest's files of `groups` (all by default) into `dest`.

    Files already present with the right digest are skipped.  Each download is streamed
    to a temporary file beside its target, hashed on the way, and renamed into place
    only when size and SHA-256 match; on any failure the temporary file is removed.
    A file that fails is reported and the others are still fetched.

    Parameters
    ----------
    dest : path
        The data directory to fill (created if needed).
    groups : names, optional
        Manifest groups to fetch, e.g. ``["body", "mocap"]``.
    mirror : str, optional
        Base URL; ``mirror/<relative path>`` replaces each file's origin URLs.
    options : FetchOptions
        Timeout, retries and back-off.
    progress : bool, optional
        Show a tqdm progress bar (on stderr); by default only when stderr is a terminal.
    """
    dest = Path(dest)
    report = FetchReport(dest)
    todo: list[DataFile] = []
    for group in select_groups(groups):
        for file in group.files:
            if check_file(dest, file).state is FileState.OK:
                report.skipped.append(file)
            else:
                todo.append(file)
    if not todo:
        return report
    with tqdm(
        total=sum(f.size for f in todo),
        unit="B",
        unit_scale=True,
        unit_divisor=1024,
        desc="fetching",
        disable=None if progress is None else not progress,
    ) as bar:
        for file in todo:
            bar.set_postfix_str(file.path, refresh=False)
            done_before = bar.n
            try:
                download_file(file, dest, urls=file_urls(file, mirror=mirror), options=options, on_bytes=bar.update)
            except FetchError as exc:
                log.info("%s", exc)
                report.failed.append((file, str(exc)))
                bar.total -= file.size  # keep the bar's total honest
                bar.n = done_before
                bar.refresh()
            else:
                report.downloaded.append(file)
                bar.n = done_before + file.size  # retries may have counted bytes twice
                bar.refresh()
    return report


def download_file(
    file: DataFile,
    dest: str | os.PathLike,
    *,
    urls: Sequence[str],
    options: FetchOptions = FetchOptions(),
    on_bytes=None,
) -> Path:
    """Download one manifest file into `dest`, trying `urls` in order; return its path.

    Raises
    ------
    ChecksumError
        No URL gave the file and at least one gave bytes that do not match the manifest.
    FetchError
        No URL gave the file (the message lists each URL's failure).
    """
    if not urls:
        raise FetchError(f"{file.path}: no URL to fetch it from")
    target = Path(dest) / file.path
    target.parent.mkdir(parents=True, exist_ok=True)
    failures: list[str] = []
    checksum_seen = False
    for url in urls:
        for attempt in range(1, options.attempts + 1):
            try:
                _download_to(url, file, target, options, on_bytes)
                log.info("fetched %s from %s", file.path, url)
                return target
            except _TransientError as exc:
                failures.append(f"{url}: {exc} (attempt {attempt}/{options.attempts})")
                if attempt < options.attempts:
                    time.sleep(options.backoff_s * 2 ** (attempt - 1))
            except ChecksumError as exc:
                checksum_seen = True
                failures.append(str(exc))
                break
            except FetchError as exc:
                failures.append(f"{url}: {exc}")
                break
    error = ChecksumError if checksum_seen else FetchError
    raise error(f"could not fetch {file.path}:\n  " + "\n  ".join(failures))


def _download_to(url: str, file: DataFile, target: Path, options: FetchOptions, on_bytes) -> None:
    """Stream `url` into a temporary file beside `target`, verify, rename; clean up on failure."""
    request = urllib.request.Request(url, headers={"User-Agent": options.user_agent})
    # A random name beside the target (same file system, so the rename is atomic); opened
    # with "x" rather than mkstemp so that the file gets the umask's mode, not 0600.
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.part")
    try:
        digest = hashlib.sha256()
        size = 0
        with open(tmp, "xb") as out:
            try:
                with urllib.request.urlopen(request, timeout=options.timeout_s) as response:
                    while chunk := response.read(options.chunk_size):
                        out.write(chunk)
                        digest.update(chunk)
                        size += len(chunk)
                        if on_bytes is not None:
                            on_bytes(len(chunk))
                        if size > file.size:
                            break
            except urllib.error.HTTPError as exc:
                message = f"HTTP {exc.code} {exc.reason}"
                if exc.code >= 500 or exc.code == 429:
                    raise _TransientError(message) from None
                raise FetchError(message) from None
            except (urllib.error.URLError, http.client.HTTPException, TimeoutError, ConnectionError) as exc:
                reason = getattr(exc, "reason", exc)
                if isinstance(reason, TimeoutError):
                    raise _TransientError(f"timed out after {options.timeout_s:g} s") from None
                raise _TransientError(f"network error: {reason}") from None
            out.flush()
            os.fsync(out.fileno())
        if size != file.size:
            raise ChecksumError(
                f"{file.path}: size mismatch from {url}: got "
                f"{'more than ' if size > file.size else ''}{size} bytes, "
                f"expected {file.size}"
            )
        got = digest.hexdigest()
        if got != file.sha256:
            raise ChecksumError(f"{file.path}: checksum mismatch from {url}: sha256 {got}, expected {file.sha256}")
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
