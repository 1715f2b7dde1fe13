"""``d2gslam download`` against a local HTTP server serving a tiny TUM-layout archive: a whole
download, a transfer that breaks and resumes (within one command and across two), a corrupted
archive, and the checksum recorded in the lock file on the first download."""

import hashlib
import json
import tarfile
import threading
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
from test_cli import assert_one_line_error, d2gslam

pytest.importorskip("pooch", reason="pooch is in the 'suite' extra: pip install -e '.[suite]'")

FOLDER = "rgbd_dataset_freiburg3_walking_xyz"
ARCHIVE = f"freiburg3/{FOLDER}.tgz"


class Server:
    """A local server of ``files`` (path -> bytes) that honours Range requests and, while
    ``breaks`` > 0, cuts each transfer after ``cut`` bytes of the body."""

    def __init__(self):
        self.files: dict[str, bytes] = {}
        self.breaks, self.cut, self.ranges = 0, 0, []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):
                body = server.files.get(self.path.lstrip("/"))
                if body is None:
                    self.send_error(404)
                    return
                start = 0
                if "Range" in self.headers:
                    server.ranges.append(self.headers["Range"])
                    start = int(self.headers["Range"].split("=")[1].rstrip("-"))
                    if start >= len(body):
                        self.send_response(416)
                        self.end_headers()
                        return
                    self.send_response(206)
                    self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
                else:
                    self.send_response(200)
                self.send_header("Content-Length", str(len(body) - start))
                self.end_headers()
                if server.breaks > 0:
                    server.breaks -= 1
                    self.wfile.write(body[start:start + server.cut])
                    self.wfile.flush()
                    self.close_connection = True
                    return
                self.wfile.write(body[start:])

            def log_message(self, *args):
                pass

        self.http = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.http.server_port}"
        threading.Thread(target=self.http.serve_forever, daemon=True).start()


@pytest.fixture
def server():
    s = Server()
    yield s
    s.http.shutdown()
    s.http.server_close()


@pytest.fixture
def archive(make_tum_folder, tmp_path) -> bytes:
    """A .tgz of a 4-frame TUM-layout folder named like fr3/walking_xyz, with 400 kB of incompressible
    padding so that a transfer can break after several read chunks."""
    folder = make_tum_folder(name=FOLDER)
    (folder / "accelerometer.bin").write_bytes(np.random.default_rng(0).bytes(400_000))
    path = tmp_path / "made.tgz"
    with tarfile.open(path, "w:gz") as tar:
        tar.add(folder, arcname=FOLDER)
    return path.read_bytes()


def download(server, root, *extra):
    return d2gslam("download", "tum", "fr3/walking_xyz", "--root", root, "--base-url", server.url, "--quiet", *extra)


def test_a_download_unpacks_where_run_reads_and_records_the_checksum(server, archive, tmp_path):
    server.files[ARCHIVE] = archive
    result = download(server, tmp_path / "data")
    assert result.returncode == 0, result.stderr
    folder = tmp_path / "data" / "tum" / FOLDER
    assert (folder / "rgb.txt").is_file() and len(list((folder / "rgb").iterdir())) == 4
    assert f"d2gslam run --config configs/tum.yaml --data {folder}" in result.stdout
    lock = json.loads((tmp_path / "data" / "datasets.lock.json").read_text())
    assert lock[f"{FOLDER}.tgz"]["sha256"] == hashlib.sha256(archive).hexdigest()
    assert lock[f"{FOLDER}.tgz"]["bytes"] == len(archive)
    assert [p.name for p in (tmp_path / "data" / "tum").iterdir()] == [FOLDER]  # no partial folder left
    run = d2gslam("run", "--config", Path(__file__).resolve().parents[2] / "configs" / "tum.yaml", "--data", folder,
                  "--out", tmp_path / "run", "--set", "tracking.iterations=3", "--set", "mapping.iterations=3",
                  "--set", "run.progress=false")
    assert run.returncode == 0, run.stderr


def test_a_broken_transfer_resumes_within_the_command(server, archive, tmp_path):
    server.files[ARCHIVE] = archive
    server.breaks, server.cut = 1, 250_000
    result = download(server, tmp_path / "data")
    assert result.returncode == 0, result.stderr
    assert len(server.ranges) == 1 and 0 < int(server.ranges[0].split("=")[1].rstrip("-")) <= 250_000
    assert (tmp_path / "data" / "archives" / f"{FOLDER}.tgz").read_bytes() == archive


def test_a_download_that_keeps_breaking_fails_and_the_next_resumes(server, archive, tmp_path):
    server.files[ARCHIVE] = archive
    server.breaks, server.cut = 3, 100_000  # every try of the first command
    failed = download(server, tmp_path / "data")
    assert_one_line_error(failed, "download failed", "run the same command again to resume it")
    assert not (tmp_path / "data" / "tum" / FOLDER).exists()
    part = tmp_path / "data" / "archives" / f"{FOLDER}.tgz.part"
    kept = part.stat().st_size
    assert 0 < kept < len(archive)
    server.ranges.clear()
    result = download(server, tmp_path / "data")
    assert result.returncode == 0, result.stderr
    assert server.ranges == [f"bytes={kept}-"] and not part.exists()
    assert (tmp_path / "data" / "tum" / FOLDER / "rgb.txt").is_file()


def test_a_corrupted_archive_is_refused_and_leaves_no_sequence(server, archive, tmp_path):
    server.files[ARCHIVE] = archive[:1000] + bytes(len(archive) - 1000)
    result = download(server, tmp_path / "data")
    assert_one_line_error(result, f"{FOLDER}.tgz", "cannot unpack it", "run the same command again")
    assert not (tmp_path / "data" / "tum").exists() or not any((tmp_path / "data" / "tum").iterdir())
    assert not (tmp_path / "data" / "datasets.lock.json").exists()
    assert not (tmp_path / "data" / "archives" / f"{FOLDER}.tgz").exists()  # removed: the next try fetches it
    server.files[ARCHIVE] = archive
    assert download(server, tmp_path / "data").returncode == 0


def test_the_recorded_checksum_is_checked_afterwards(server, archive, tmp_path):
    server.files[ARCHIVE] = archive
    assert download(server, tmp_path / "data").returncode == 0
    stored = tmp_path / "data" / "archives" / f"{FOLDER}.tgz"
    again = download(server, tmp_path / "data")  # the folder is there; the kept archive is checked
    assert again.returncode == 0 and stored.read_bytes() == archive
    changed = bytearray(archive)
    changed[-10] ^= 0xFF
    server.files[ARCHIVE] = bytes(changed)  # the server now serves something else
    stored.unlink()
    import shutil

    shutil.rmtree(tmp_path / "data" / "tum" / FOLDER)
    result = download(server, tmp_path / "data")
    assert_one_line_error(result, "SHA-256 is not the one recorded", "datasets.lock.json", f"{FOLDER}.tgz")
    assert not (tmp_path / "data" / "tum" / FOLDER).exists()
    (tmp_path / "data" / "datasets.lock.json").write_text("[1, 2]")
    assert_one_line_error(download(server, tmp_path / "data"), "datasets.lock.json", "not a lock file")


def test_a_bonn_zip_unpacks_and_a_corrupt_member_is_refused(server, make_tum_folder, tmp_path):
    """Bonn's archives are zip files; the reader uses Bonn's 640x480 camera, so the frames are 640x480."""
    folder = make_tum_folder(name="rgbd_bonn_balloon", size=(640, 480), intrinsics=False)
    path = tmp_path / "made.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zipped:
        for file in sorted(folder.rglob("*")):
            zipped.write(file, Path("rgbd_bonn_balloon") / file.relative_to(folder))
    good = path.read_bytes()
    at = good.index(b"rgbd_bonn_balloon/depth.txt") + 200  # inside that member's compressed data
    server.files["rgbd_bonn_balloon.zip"] = good[:at] + bytes([good[at] ^ 0xFF]) + good[at + 1:]
    bad = d2gslam("download", "bonn", "balloon", "--root", tmp_path / "data", "--base-url", server.url, "--quiet")
    assert_one_line_error(bad, "rgbd_bonn_balloon.zip", "cannot unpack it")
    assert not (tmp_path / "data" / "bonn" / "rgbd_bonn_balloon").exists()
    server.files["rgbd_bonn_balloon.zip"] = good
    result = d2gslam("download", "bonn", "rgbd_bonn_balloon", "--root", tmp_path / "data", "--base-url", server.url,
                     "--quiet")
    assert result.returncode == 0, result.stderr
    assert "--config configs/bonn.yaml" in result.stdout
    assert (tmp_path / "data" / "bonn" / "rgbd_bonn_balloon" / "rgb.txt").is_file()


def test_names_and_missing_extras_are_one_line(server, tmp_path, monkeypatch):
    assert_one_line_error(d2gslam("download", "tum", "fr3/walking_xzy", "--root", tmp_path), "did you mean")
    (tmp_path / "a_file").write_text("x")
    assert_one_line_error(download(server, tmp_path / "a_file"), "--root", "cannot make this folder")
    assert_one_line_error(download(server, tmp_path / "data", "--base-url", "notaurl"), "download failed")
    monkeypatch.setitem(__import__("sys").modules, "pooch", None)
    assert_one_line_error(download(server, tmp_path / "data"), "pooch is not installed", ".[suite]")
