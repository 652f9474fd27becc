"""``csdream data davis | kinetics | list`` against a loopback HTTP server (no network).

The server serves a DAVIS-like zip and small mp4 videos built here, honours ``Range: bytes=N-``,
and can drop the connection after K bytes of a first request, ignore ranges, or answer 404. The
commands run through the real executable (``python -m csdream_cli``).
"""

from __future__ import annotations

import csv
import hashlib
import http.server
import io
import json
import os
import re
import struct
import subprocess
import sys
import threading
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from csdream_cli.data.download import ByteProgress, download
from csdream_cli.errors import CsdreamError

cv2 = pytest.importorskip("cv2")

ARCHIVE = "DAVIS-2017-trainval-480p.zip"
#: DAVIS-like videos: name -> frame count (64x48 JPEGs)
FOLDERS = {"bear": 5, "blackswan": 4, "camel": 3}
#: Kinetics-like videos served: youtube_id -> seconds at 10 fps (32x32)
VIDEOS = {"Aaa111": 3, "Abb222": 3, "Bcc333": 3}
GONE = "Agone44"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "csdream_cli", "data", *args], capture_output=True, text=True,
                          timeout=180, check=False, env={**os.environ, "COLUMNS": "200"})


def error_lines(proc: subprocess.CompletedProcess) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.strip()]


# --------------------------------------------------------------------------- the loopback server


@dataclass
class Served:
    """What the server serves and how it misbehaves; ``log`` holds (path, Range header, status)."""

    files: dict[str, bytes] = field(default_factory=dict)
    drop_after: dict[str, int] = field(default_factory=dict)  # path -> bytes sent before hanging up, once
    ignore_range: bool = False
    log: list[tuple[str, str | None, int]] = field(default_factory=list)
    url: str = ""


class Handler(http.server.BaseHTTPRequestHandler):
    def do_GET(self) -> None:  # http.server's name for it
        state: Served = self.server.state  # type: ignore[attr-defined]
        path, wanted = self.path.split("?")[0], self.headers.get("Range")
        data = state.files.get(path)
        if data is None:
            state.log.append((path, wanted, 404))
            self.send_error(404)
            return
        start = 0
        match = re.fullmatch(r"bytes=(\d+)-", wanted or "")
        if match and not state.ignore_range:
            start = int(match[1])
            if start >= len(data):
                state.log.append((path, wanted, 416))
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{len(data)}")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
        status = 206 if start else 200
        state.log.append((path, wanted, status))
        self.send_response(status)
        if start:
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
        self.send_header("Content-Type", "video/mp4" if path.endswith(".mp4") else "application/octet-stream")
        self.send_header("Content-Length", str(len(data) - start))
        self.end_headers()
        drop = state.drop_after.pop(path, None)
        self.wfile.write(data[start:] if drop is None else data[start:start + drop])
        if drop is not None:
            self.wfile.flush()
            self.close_connection = True

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def server():
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    httpd.daemon_threads = True
    httpd.state = Served(url=f"http://127.0.0.1:{httpd.server_address[1]}")  # type: ignore[attr-defined]
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    yield httpd.state  # type: ignore[attr-defined]
    httpd.shutdown()
    httpd.server_close()


# --------------------------------------------------------------------------- the data


@pytest.fixture(scope="module")
def davis_zip(tmp_path_factory) -> Path:
    """A DAVIS-like trainval zip (stored, not compressed), with 600 kB of noise so that the
    download takes several chunks."""
    here = tmp_path_factory.mktemp("davis_src")
    rng = np.random.default_rng(0)
    archive = here / ARCHIVE
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_STORED) as zf:
        for name, frames in FOLDERS.items():
            for index in range(frames):
                ok, jpg = cv2.imencode(".jpg", rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
                zf.writestr(f"DAVIS/JPEGImages/480p/{name}/{index:05d}.jpg", jpg.tobytes())
        zf.writestr("DAVIS/Annotations/noise.bin", rng.bytes(600_000))
        zf.writestr("DAVIS/README.md", "DAVIS-like test archive\n")
    return archive


@pytest.fixture(scope="module")
def videos(tmp_path_factory) -> dict[str, bytes]:
    """``/<youtube_id>.mp4`` -> an mp4v video of 32x32 frames at 10 fps whose gray level is the frame index."""
    here = tmp_path_factory.mktemp("videos")
    served = {}
    for youtube_id, seconds in VIDEOS.items():
        path = here / f"{youtube_id}.mp4"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 10, (32, 32))
        for index in range(10 * seconds):
            writer.write(np.full((32, 32, 3), 8 * index, np.uint8))
        writer.release()
        served[f"/{youtube_id}.mp4"] = path.read_bytes()
    return served


ANNOTATIONS = [
    ("driving car", "Bcc333", 1, 2, "train"),
    ("driving car", "Aaa111", 1, 2, "train"),
    ("driving car", "Abb222", 0, 3, "train"),
    ("driving car", GONE, 1, 2, "train"),
    ("driving car", "Aval55", 1, 2, "val"),  # another split: not selected
    ("driving tractor", "Attt66", 1, 2, "train"),  # another class: not selected
]


def annotations_csv() -> bytes:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["label", "youtube_id", "time_start", "time_end", "split", "is_cc"])
    writer.writerows([(*row, 0) for row in ANNOTATIONS])
    return out.getvalue().encode()


def frame_count(path: Path) -> int:
    capture = cv2.VideoCapture(str(path))
    count = 0
    while capture.read()[0]:
        count += 1
    capture.release()
    return count


# --------------------------------------------------------------------------- davis


def test_an_interrupted_davis_download_resumes_with_a_range_request_and_extracts(server, davis_zip, tmp_path):
    data = davis_zip.read_bytes()
    server.files["/" + ARCHIVE] = data
    server.drop_after["/" + ARCHIVE] = 200_000
    digest = hashlib.sha256(data).hexdigest()
    to = tmp_path / "data"
    proc = run("davis", "--to", str(to), "--url", f"{server.url}/{ARCHIVE}", "--sha256", digest.upper())
    assert proc.returncode == 0, proc.stderr
    # the first request was cut after 200000 bytes; the second asked for the rest
    assert server.log == [("/" + ARCHIVE, None, 200), ("/" + ARCHIVE, "bytes=200000-", 206)]
    assert (to / ARCHIVE).read_bytes() == data and not (to / f"{ARCHIVE}.part").exists()
    # progress without a terminal: a line per 10%, the resume said
    assert f"{ARCHIVE}: connection closed after 200000 of {len(data)} bytes; trying again in 1 s" in proc.stderr
    assert f"resuming after {200_000 / 1000:.1f} kB" in proc.stderr
    assert f"{ARCHIVE}: 50% (" in proc.stderr and f"{ARCHIVE}: 100%" in proc.stderr
    frames = to / "DAVIS" / "JPEGImages" / "480p"
    assert sorted(p.name for p in frames.iterdir()) == sorted(FOLDERS)
    assert len(list((frames / "bear").glob("*.jpg"))) == FOLDERS["bear"]
    assert f"--set simulator.distractor.path={frames}" in proc.stdout.splitlines()
    record = json.loads((to / "csdream-data.json").read_text())
    assert record["sha256"] == digest and record["sha256_verified_against"] == digest
    assert record["size"] == len(data) and record["url"] == f"{server.url}/{ARCHIVE}"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00", record["date"])
    assert not list(to.glob(".csdream-extract-*"))


def test_a_sha256_mismatch_is_one_line_keeps_the_download_and_extracts_nothing(server, davis_zip, tmp_path):
    data = davis_zip.read_bytes()
    server.files["/" + ARCHIVE] = data
    to = tmp_path / "data"
    proc = run("davis", "--to", str(to), "--url", f"{server.url}/{ARCHIVE}", "--sha256", "0" * 64, "--no-progress")
    assert proc.returncode == 2
    lines = [line for line in error_lines(proc) if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    actual = hashlib.sha256(data).hexdigest()
    assert f"SHA-256 mismatch for '{to / ARCHIVE}.part': expected {'0' * 64}, got {actual}" in lines[0]
    assert "delete it to download again" in lines[0]
    assert (to / f"{ARCHIVE}.part").read_bytes() == data
    assert sorted(p.name for p in to.iterdir()) == [f"{ARCHIVE}.part"]  # no DAVIS/, no manifest


def _corrupt_member(archive: Path, member: str, out: Path) -> None:
    """A copy of ``archive`` with one byte of ``member``'s stored data flipped (its CRC-32 no longer matches)."""
    data = bytearray(archive.read_bytes())
    with zipfile.ZipFile(archive) as zf:
        offset = zf.getinfo(member).header_offset
    name_len, extra_len = struct.unpack("<HH", data[offset + 26:offset + 30])
    data[offset + 30 + name_len + extra_len + 100] ^= 0xFF
    out.write_bytes(bytes(data))


def test_a_corrupt_archive_is_one_line_and_nothing_is_half_extracted(davis_zip, tmp_path):
    bad = tmp_path / "bad.zip"
    _corrupt_member(davis_zip, "DAVIS/JPEGImages/480p/blackswan/00001.jpg", bad)
    before = bad.read_bytes()
    to = tmp_path / "data"
    proc = run("davis", "--to", str(to), "--from-archive", str(bad), "--no-progress")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = [line for line in error_lines(proc) if line.startswith("error:")]
    assert len(lines) == 1
    assert f"archive '{bad}' is corrupt (Bad CRC-32 for file 'DAVIS/JPEGImages/480p/blackswan/00001.jpg')" in lines[0]
    assert "nothing was extracted" in lines[0]
    assert not to.exists()  # the members extracted before the bad one went with the temporary folder
    assert bad.read_bytes() == before


def test_from_archive_needs_no_network_and_list_names_the_davis_presets(cli, davis_zip, tmp_path):
    to = tmp_path / "data"
    # an address nothing listens on: any attempt to use the network would fail
    proc = run("davis", "--to", str(to), "--from-archive", str(davis_zip), "--url", "http://127.0.0.1:9/x.zip")
    assert proc.returncode == 0, proc.stderr
    record = json.loads((to / "csdream-data.json").read_text())
    assert record["url"] is None and record["source"] == str(davis_zip)
    assert record["sha256"] == hashlib.sha256(davis_zip.read_bytes()).hexdigest()
    assert not (to / ARCHIVE).exists()  # read in place, not copied
    frames = to / "DAVIS" / "JPEGImages" / "480p"
    assert f"DAVIS 2017: {len(FOLDERS)} videos in '{frames}'" in " ".join(proc.stdout.split())

    listed = cli("data", "list", str(to))  # in-process: the executable's start is paid above
    assert listed.exit_code == 0, listed.output
    lines = listed.stdout.splitlines()
    assert f"DAVIS root '{to}': its frames are in '{frames}'" in lines
    assert re.search(r"^  bear\s+5 frames  64x48$", listed.stdout, re.M)
    assert re.search(r"^  camel\s+3 frames  64x48$", listed.stdout, re.M)
    assert f"total: 3 frame folders ({sum(FOLDERS.values())} frames)" in lines
    assert f"presets that can use it (--set simulator.distractor.path={frames}):" in lines
    assert "  walker_run_cb: all 3 video folders" in lines
    assert not any(line.startswith("  walker_run_gb") for line in lines)  # no video files here


def test_a_to_folder_that_cannot_be_made_is_one_line(davis_zip, tmp_path):
    (tmp_path / "somefile").write_text("a file, not a folder\n")
    proc = run("davis", "--to", str(tmp_path / "somefile" / "sub"), "--from-archive", str(davis_zip))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert error_lines(proc) == [f"error: '{tmp_path / 'somefile' / 'sub'}' cannot be used: a part of it is a file, "
                                 "not a folder; give a path whose parents are folders"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["somefile"]


# a read-only --to (exit 4, nothing written) is a cell of tests/test_failure_classes.py's matrix,
# which makes the folder read-only even for root (a read-only bind mount)


# --------------------------------------------------------------------------- the downloader itself


def _quiet() -> tuple[ByteProgress, io.StringIO]:
    out = io.StringIO()
    return ByteProgress(Console(file=out, width=200), bar=False), out


def test_a_server_that_ignores_range_restarts_from_zero(server, tmp_path):
    data = bytes(range(256)) * 1000
    server.files["/f.bin"] = data
    server.ignore_range = True
    dest = tmp_path / "f.bin"
    (tmp_path / "f.bin.part").write_bytes(b"x" * 5000)  # a stale partial download
    progress, out = _quiet()
    done = download(f"{server.url}/f.bin", dest, progress, backoff_s=0.01)
    assert server.log == [("/f.bin", "bytes=5000-", 200)]
    assert dest.read_bytes() == data and done.sha256 == hashlib.sha256(data).hexdigest()
    assert "the server ignored the resume request; starting again from zero" in out.getvalue()


def test_a_complete_part_answered_416_is_verified_and_renamed(server, tmp_path):
    data = b"complete" * 100
    server.files["/f.bin"] = data
    (tmp_path / "f.bin.part").write_bytes(data)
    done = download(f"{server.url}/f.bin", tmp_path / "f.bin", _quiet()[0])
    assert server.log == [("/f.bin", f"bytes={len(data)}-", 416)]
    assert done.size == len(data) and (tmp_path / "f.bin").read_bytes() == data


def test_a_missing_file_is_one_error_naming_the_url(server, tmp_path):
    with pytest.raises(CsdreamError, match=r"'http://127\.0\.0\.1:\d+/nope\.zip' answered HTTP 404"):
        download(f"{server.url}/nope.zip", tmp_path / "nope.zip", _quiet()[0])
    assert not list(tmp_path.iterdir())


def test_the_bar_shows_bytes_and_speed_on_a_terminal():
    out = io.StringIO()
    progress = ByteProgress(Console(file=out, force_terminal=True, width=120), bar=True)
    progress.start("thing.zip", 2_000_000)
    progress.advance(500_000)
    time.sleep(0.2)
    progress.advance(500_000)
    progress.finish()
    text = out.getvalue()
    assert "downloading thing.zip" in text and "1.0/2.0 MB" in text and re.search(r"\d MB/s", text)


# --------------------------------------------------------------------------- kinetics


def kinetics_args(server: Served, to: Path, *extra: str) -> list[str]:
    return ["kinetics", "--class", "driving car", "--to", str(to), "--annotations", f"{server.url}/train.csv",
            "--url-template", server.url + "/{youtube_id}.mp4", "--jobs", "2", *extra]


def test_kinetics_fetches_cuts_lists_the_gone_and_a_rerun_skips(cli, server, videos, tmp_path):
    pytest.importorskip("yt_dlp")
    server.files.update(videos)
    server.files["/train.csv"] = annotations_csv()
    to = tmp_path / "driving_car"
    proc = run(*kinetics_args(server, to))
    assert proc.returncode == 0, proc.stderr
    manifest = to / "manifest.csv"
    rows = {row["youtube_id"]: row for row in csv.DictReader(manifest.open())}
    assert sorted(rows) == sorted(["Aaa111", "Abb222", "Bcc333", GONE])  # the class and split asked for only
    assert {k: r["status"] for k, r in rows.items()} == {"Aaa111": "ok", "Abb222": "ok", "Bcc333": "ok", GONE: "gone"}
    assert "404" in rows[GONE]["message"] and rows[GONE]["file"] == f"{GONE}_000001_000002.mp4"
    assert not (to / rows[GONE]["file"]).exists()
    # cut by frame index: [1 s, 2 s) at 10 fps is frames 10..19, [0 s, 3 s) the whole 30
    cut = to / "Aaa111_000001_000002.mp4"
    assert abs(frame_count(cut) - 10) <= 1 and rows["Aaa111"]["frames"] == str(frame_count(cut))
    capture = cv2.VideoCapture(str(cut))
    first = capture.read()[1]
    capture.release()
    assert abs(int(first.mean()) - 8 * 10) <= 6  # the window starts at frame 10 (gray level 80)
    assert abs(frame_count(to / "Abb222_000000_000003.mp4") - 30) <= 1
    assert f"3 of 4 clips fetched, 1 gone (see {manifest})" in " ".join(proc.stdout.split())
    assert f"--set simulator.distractor.path={to}" in proc.stdout.splitlines()
    assert re.search(rf"\[\d/4\] {GONE}_000001_000002\.mp4: gone: ", proc.stderr)
    record = json.loads((to / "manifest.json").read_text())
    assert record["class"] == "driving car" and record["counts"] == {"ok": 3, "gone": 1}
    assert (to / "annotations" / "train.csv").read_bytes() == annotations_csv()
    assert not list(to.glob(".csdream-partial-*"))

    served_before = len(server.log)
    again = cli("data", *kinetics_args(server, to))  # in-process: the executable's start is paid above
    assert again.exit_code == 0, again.output
    # nothing downloaded again (the annotations neither): only the gone clip was asked for again
    assert {path for path, _, _ in server.log[served_before:]} == {f"/{GONE}.mp4"}
    statuses = {r["youtube_id"]: r["status"] for r in csv.DictReader(manifest.open())}
    assert statuses == {"Aaa111": "skipped", "Abb222": "skipped", "Bcc333": "skipped", GONE: "gone"}
    assert "3 of 4 clips present (0 fetched now, 3 already there), 1 gone" in " ".join(again.stdout.split())

    listed = cli("data", "list", str(to))  # in-process: the executable ran twice above
    assert listed.exit_code == 0, listed.output
    lines = listed.stdout.splitlines()
    assert re.search(r"^  Aaa111_000001_000002\.mp4\s+10 frames\s+1\.0 s  32x32  10 fps$", listed.stdout, re.M)
    assert re.search(r"^  Abb222_000000_000003\.mp4\s+30 frames\s+3\.0 s  32x32  10 fps$", listed.stdout, re.M)
    assert "total: 3 videos (50 frames, 5.0 s)" in lines
    assert "  walker_run_gb: 2 of 3 videos (select 'A*', max 16; fewer than the 16 it asks for)" in lines
    assert "  walker_run_gb_split: 2 train + 1 eval of 3 videos (split 0.8, alphabetical)" in lines
    assert not any(line.startswith("  walker_run_cb") for line in lines)


def test_kinetics_limit_takes_the_first_ids_alphabetically(cli, server, videos, tmp_path):
    pytest.importorskip("yt_dlp")
    server.files.update(videos)
    source = tmp_path / "train.csv"
    source.write_bytes(annotations_csv())
    to = tmp_path / "clips"
    result = cli("data", "kinetics", "--class", "driving_car", "--to", str(to), "--annotations", str(source),
                 "--url-template", server.url + "/{youtube_id}.mp4", "--limit", "2", "--no-progress")
    assert result.exit_code == 0, result.output
    assert [r["youtube_id"] for r in csv.DictReader((to / "manifest.csv").open())] == ["Aaa111", "Abb222"]
    assert sorted(p.name for p in to.glob("*.mp4")) == ["Aaa111_000001_000002.mp4", "Abb222_000000_000003.mp4"]
    assert {path for path, _, _ in server.log} == {"/Aaa111.mp4", "/Abb222.mp4"}


def test_an_unknown_class_is_one_line_with_a_did_you_mean_and_writes_nothing(tmp_path):
    pytest.importorskip("yt_dlp")
    source = tmp_path / "train.csv"
    source.write_bytes(annotations_csv())
    to = tmp_path / "clips"
    proc = run("kinetics", "--class", "drivng car", "--to", str(to), "--annotations", str(source))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert error_lines(proc) == ["error: unknown Kinetics-400 class 'drivng car' (did you mean 'driving car'?); "
                                 "choose from: driving car, driving tractor"]
    assert not to.exists()


def test_a_missing_yt_dlp_is_one_line_naming_the_extra(cli, monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "yt_dlp", None)  # import yt_dlp now raises ImportError
    result = cli("data", "kinetics", "--class", "driving car", "--to", str(tmp_path / "clips"))
    assert result.exit_code == 2
    assert "yt-dlp is not installed" in result.output and "pip install 'csdream[data]'" in result.output
    assert not (tmp_path / "clips").exists()


def test_list_of_a_missing_folder_is_one_line(cli, tmp_path):
    result = cli("data", "list", str(tmp_path / "nowhere"))
    assert result.exit_code == 2
    assert f"error: '{tmp_path / 'nowhere'}' does not exist; check the path" in " ".join(result.output.split())


def test_list_json_counts_frame_folders(cli, tmp_path):
    for name, frames in (("dog", 2), ("cows", 3)):
        (tmp_path / name).mkdir()
        for index in range(frames):
            cv2.imwrite(str(tmp_path / name / f"{index:05d}.jpg"), np.zeros((12, 20, 3), np.uint8))
    result = cli("data", "list", str(tmp_path), "--json")
    assert result.exit_code == 0
    report = json.loads(result.stdout)
    assert report["frame_folders"] == [{"name": "cows", "frames": 3, "width": 20, "height": 12},
                                       {"name": "dog", "frames": 2, "width": 20, "height": 12}]
    assert report["total"]["folder_frames"] == 5 and report["videos"] == [] and report["davis_root"] is False
    uses = {p["preset"]: p for p in report["presets"]}
    assert uses["walker_run_cb"]["used"] == 2 and uses["walker_run_cb"]["detail"] == "all 2 video folders"
