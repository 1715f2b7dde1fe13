"""``d2gslam download``: fetch a public sequence's archive and unpack it where ``d2gslam run`` reads it.

Layout under ``ROOT`` (``--root``, default ``datasets``):

* ``ROOT/archives/<archive>``: the downloaded archive, kept (a later ``download`` of the same
  sequence checks it instead of fetching it again); ``<archive>.part`` while a transfer is
  unfinished, resumed from where it stopped by the next ``download``.
* ``ROOT/<dataset>/<folder>/``: the unpacked sequence, in the TUM layout (``catalog.py``).
* ``ROOT/datasets.lock.json``: the SHA-256 and size of every archive unpacked so far, written
  after its first successful unpack and checked on every later use of the archive (the datasets
  publish no checksums, so the first download is the reference).

The sequence folder appears only when the archive was complete, matched its recorded checksum,
unpacked without error and reads as a sequence: the archive is unpacked into a hidden sibling
folder that is renamed into place at the end, so a failed or partial download never leaves a
folder that ``run`` would accept.
"""

import gzip
import hashlib
import json
import os
import shutil
import sys
import tarfile
import uuid
import zipfile
import zlib
from pathlib import Path

from d2gslam_warp.bench.catalog import Entry
from d2gslam_warp.errors import InputError
from d2gslam_warp.io.trajectory import write_text_atomic

LOCK_NAME = "datasets.lock.json"
"""The file under ``ROOT`` recording every archive's checksum."""
CHUNK = 1 << 16
"""Bytes read at a time from the server: small, so that little is lost when a transfer breaks."""
SUITE_EXTRA = 'pip install "d2gslam-warp[suite]" (or, in a clone: pip install -e ".[suite]")'
"""What to install for ``download`` and ``suite``."""


def require(module: str):
    """Import an optional dependency of the ``suite`` extra, or say which extra to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(f"{module} is not installed; {SUITE_EXTRA}") from None


def make_folder(path: Path, option: str) -> None:
    """Create ``path`` (and its parents), or say in one line why it cannot be (``option`` names it)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot make this folder ({exc.strerror})") from None


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


class ResumingDownloader:
    """A pooch downloader that appends to ``part`` with an HTTP Range request when an earlier
    transfer stopped part way, checks the size against the server's Content-Length, and shows a
    progress bar (bytes, rate, time left).

    pooch hands every attempt a fresh temporary ``output_file``; the bytes received live in
    ``part`` until the transfer is complete, then are moved there.
    """

    def __init__(self, part: Path, progress: bool, timeout: float = 30.0):
        self.part, self.progress, self.timeout = part, progress, timeout

    def __call__(self, url: str, output_file, pooch) -> None:
        requests = require("requests")
        from tqdm import tqdm

        have = self.part.stat().st_size if self.part.is_file() else 0
        headers = {"Range": f"bytes={have}-"} if have else {}
        with requests.get(url, headers=headers, stream=True, timeout=self.timeout) as response:
            if response.status_code == 416:  # the part already holds everything
                total = have
            else:
                response.raise_for_status()
                resumed = have and response.status_code == 206
                if not resumed:
                    have = 0
                size = response.headers.get("Content-Length")
                total = have + int(size) if size is not None else None
                with (open(self.part, "ab" if resumed else "wb") as f,
                      tqdm(total=total, initial=have, unit="B", unit_scale=True, desc=f"downloading {Path(url).name}",
                           file=sys.stderr, disable=not self.progress, dynamic_ncols=True) as bar):
                    for block in response.iter_content(CHUNK):
                        f.write(block)
                        bar.update(len(block))
        got = self.part.stat().st_size
        if total is not None and got != total:
            raise requests.exceptions.ConnectionError(f"{url}: {got} of {total} bytes received")
        shutil.move(str(self.part), str(output_file))


def read_lock(root: Path) -> dict:
    path = root / LOCK_NAME
    if not path.is_file():
        return {}
    try:
        lock = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a lock file written by 'd2gslam download' ({exc})") from None
    if not isinstance(lock, dict) or not all(isinstance(v, dict) and isinstance(v.get("sha256"), str)
                                             for v in lock.values()):
        raise InputError(f"{path}: not a lock file written by 'd2gslam download' (expected an entry with a "
                         "'sha256' per archive)")
    return lock


def fetch_archive(entry: Entry, root: Path, base_url: str | None, progress: bool) -> Path:
    """The archive of ``entry`` under ``ROOT/archives``, downloaded (or resumed) when missing and
    checked against the lock file's checksum when one is recorded."""
    pooch = require("pooch")
    requests = require("requests")
    pooch.get_logger().setLevel("WARNING")
    archives = root / "archives"
    archives.mkdir(parents=True, exist_ok=True)
    recorded = read_lock(root).get(entry.archive_name)
    known = f"sha256:{recorded['sha256']}" if recorded else None
    url = entry.url(base_url)
    downloader = ResumingDownloader(archives / f"{entry.archive_name}.part", progress)
    try:
        store = pooch.create(path=archives, base_url="", registry={entry.archive_name: known},
                             urls={entry.archive_name: url}, retry_if_failed=2)
        path = store.fetch(entry.archive_name, downloader=downloader)
    except requests.exceptions.RequestException as exc:
        raise InputError(f"{url}: download failed ({exc}); run the same command again to resume it") from None
    except ValueError:  # pooch: the hash does not match the recorded one
        raise InputError(f"{url}: the archive's SHA-256 is not the one recorded in {root / LOCK_NAME} at its first "
                         f"download (the server's copy changed, or the transfer was corrupted); run again, or delete "
                         f"the entry {entry.archive_name!r} there to accept the new archive") from None
    return Path(path)


def unpack(archive: Path, target: Path) -> None:
    """Extract ``archive`` (.tgz or .zip) into the empty folder ``target``, after checking the whole
    compressed stream (zip: every member's CRC) and refusing links and members that would land
    outside it; an archive that fails is removed (so the next download fetches it again)."""
    try:
        if archive.name.endswith((".tgz", ".tar.gz")):
            with gzip.open(archive) as stream:  # the whole stream first: tarfile stops quietly at a bad block
                while stream.read(1 << 20):
                    pass
            with tarfile.open(archive) as tar:
                members = tar.getmembers()
                for member in members:
                    if not (member.isfile() or member.isdir()) or not inside(target, target / member.name):
                        raise tarfile.TarError(f"member {member.name} is a link or lies outside the archive's folder")
                tar.extractall(target, members=members)
        else:
            with zipfile.ZipFile(archive) as zipped:
                bad = zipped.testzip()
                if bad is not None:
                    raise zipfile.BadZipFile(f"member {bad} is corrupt")
                zipped.extractall(target)
    except (tarfile.TarError, zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
        archive.unlink(missing_ok=True)
        raise InputError(f"{archive}: cannot unpack it ({exc}); removed it: run the same command again to fetch it "
                         "again") from None


def inside(folder: Path, path: Path) -> bool:
    """Whether ``path`` (not yet existing) would lie within ``folder``."""
    return os.path.commonpath([folder.resolve(), path.resolve()]) == str(folder.resolve())


def download(entry: Entry, root: str | os.PathLike, base_url: str | None = None, progress: bool = True) -> Path:
    """Download and unpack ``entry`` under ``root``; returns the sequence's folder.

    A folder already there is left as it is (its archive, when kept, is checked against the lock
    file; when removed, it is not fetched again).

    Raises:
        InputError: the download failed (run again to resume), the archive does not match its
            recorded checksum, cannot be unpacked, or does not hold the sequence's folder.
    """
    from d2gslam_warp.config import load_config
    from d2gslam_warp.data.open import open_sequence

    root = Path(root)
    make_folder(root, "--root")
    folder = root / entry.dataset / entry.folder
    if folder.is_dir():
        if (root / "archives" / entry.archive_name).is_file():
            fetch_archive(entry, root, base_url, progress)  # checked against the lock file
        return folder
    archive = fetch_archive(entry, root, base_url, progress)
    folder.parent.mkdir(parents=True, exist_ok=True)
    scratch = folder.parent / f".{entry.folder}.{uuid.uuid4().hex[:12]}.partial"
    scratch.mkdir()
    try:
        unpack(archive, scratch)
        inside = scratch / entry.folder
        if not (inside / "rgb.txt").is_file():
            raise InputError(f"{archive}: holds no {entry.folder}/rgb.txt (not the archive of {entry.short}); "
                             "remove it to fetch it again")
        config = load_config(None, [f"data.format={entry.config}"])
        open_sequence(inside, config.data, config.camera)  # lists, files and the first image readable
        os.rename(inside, folder)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    lock = read_lock(root)
    if entry.archive_name not in lock:
        lock[entry.archive_name] = {"sha256": sha256_of(archive), "bytes": archive.stat().st_size,
                                    "url": entry.url(base_url), "folder": f"{entry.dataset}/{entry.folder}"}
        write_text_atomic(root / LOCK_NAME, json.dumps(lock, indent=2, sort_keys=True) + "\n")
    return folder


def run_command(entry: Entry, folder: Path) -> str:
    """The ``d2gslam run`` command for a downloaded sequence."""
    return f"d2gslam run --config configs/{entry.config}.yaml --data {folder} --out runs/{entry.folder}"
