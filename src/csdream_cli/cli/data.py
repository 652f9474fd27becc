"""``csdream data davis | kinetics | list``: get the distractor data sets, see what a folder holds."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from ..data import davis as davis_data
from ..data import kinetics as kinetics_data
from ..data.download import ByteProgress
from ..data.inventory import Inventory, scan
from ..data.ytdlp import check_yt_dlp
from ..errors import ConfigError, unknown_name
from ..rundir import check_writable
from .common import console, err_console, handle_errors

data_app = typer.Typer(
    help="Get the distractor data sets (DAVIS 2017 for CB, Kinetics-400 clips for GB) and see what a folder holds.",
    no_args_is_help=True,
)

NO_PROGRESS_HELP = "no progress bar (off anyway when stderr is not a terminal): a line every 10% instead"


def _byte_progress(no_progress: bool) -> ByteProgress:
    return ByteProgress(err_console, bar=not no_progress and err_console.is_terminal)


def _folder(value: str, what: str) -> Path:
    """The folder ``value`` names; an empty value is refused (it would mean the current folder)."""
    if not value.strip():
        raise ConfigError(f"{what} '{value}' is empty: give a folder")
    return Path(value).expanduser()


def _note(message: str) -> None:
    err_console.print(escape(message), highlight=False, soft_wrap=True)


@data_app.command("davis")
@handle_errors
def davis(
    to_arg: str = typer.Option(..., "--to", help="folder to download and extract into (created if missing)"),
    from_archive: Path | None = typer.Option(None, "--from-archive", help="a copy of the zip you already have "
                                             "(no network; it is read in place, not copied)"),
    sha256: str | None = typer.Option(None, "--sha256", help="the SHA-256 the archive must have (e.g. the one "
                                      "another machine recorded); DAVIS publishes none"),
    url: str = typer.Option(davis_data.DAVIS_URL, "--url", help="where to download the archive from"),
    keep_archive: bool = typer.Option(True, "--keep-archive/--delete-archive",
                                      help="keep the downloaded zip (about 800 MB) after extracting it"),
    no_progress: bool = typer.Option(False, "--no-progress", help=NO_PROGRESS_HELP),
) -> None:
    """Download DAVIS 2017 trainval 480p (the CB presets' 90 videos, about 800 MB), verify and extract it.

    A partial download resumes (HTTP Range on a .part file). DAVIS publishes no checksum: every zip
    member's CRC-32 is verified while extracting, the archive's SHA-256 against --sha256 when given,
    and the SHA-256 computed is recorded with the URL, size and date in DIR/csdream-data.json so that
    two machines can compare. Nothing is half-extracted: the archive is extracted into a temporary
    folder renamed into place when complete. Prints the --set simulator.distractor.path=... to use.
    """
    to = _folder(to_arg, "--to")
    result = davis_data.fetch_davis(to, _byte_progress(no_progress), url=url, from_archive=from_archive,
                                    sha256=sha256, keep_archive=keep_archive)
    record = result.record
    if result.already_there:
        _note(f"already downloaded and extracted on {record.get('date', '?')} (see {to / davis_data.MANIFEST})")
    videos = davis_data.count_videos(result.frames)
    if not videos:
        raise ConfigError(f"the archive holds no {davis_data.FRAMES.as_posix()} folder of videos: it is not the "
                          f"DAVIS 2017 trainval 480p archive (extracted: {', '.join(record.get('extracted', []))})")
    console.print(escape(f"DAVIS 2017: {videos} videos in '{result.frames}'; SHA-256 {record.get('sha256')} "
                         f"({record.get('size')} bytes) recorded in {to / davis_data.MANIFEST}"),
                  highlight=False, soft_wrap=True)
    typer.echo(f"--set simulator.distractor.path={result.frames}")


@data_app.command("kinetics")
@handle_errors
def kinetics(
    label: str = typer.Option(..., "--class", help="Kinetics-400 class, e.g. 'driving car' (the GB presets')"),
    to_arg: str = typer.Option(..., "--to", help="folder for the clips and their manifest (created if missing)"),
    split: str = typer.Option("train", "--split", help="train | val | test"),
    annotations: str | None = typer.Option(None, "--annotations", help="annotation CSV file or URL (default: the "
                                           "official list of --split, downloaded into DIR/annotations/)"),
    select: str | None = typer.Option(None, "--select", help="only clips whose file name matches this shell "
                                      "pattern, e.g. 'A*' (the GB presets' select)"),
    limit: int | None = typer.Option(None, "--limit", min=1, help="only the first N clips, by youtube_id"),
    jobs: int = typer.Option(4, "--jobs", min=1, max=32, help="downloads at a time"),
    url_template: str = typer.Option(kinetics_data.URL_TEMPLATE, "--url-template",
                                     help="the video's address, with {youtube_id}"),
    no_progress: bool = typer.Option(False, "--no-progress", help="no progress bar: one line per clip"),
) -> None:
    """Fetch the clips of one Kinetics-400 class with yt-dlp, cut to their annotated windows.

    Clips are named {youtube_id}_{start:06d}_{end:06d}.mp4. Videos that left YouTube are listed as
    'gone' in DIR/manifest.json and DIR/manifest.csv (with the reason), never a failure of the
    whole command; clips already in DIR are 'skipped', so a re-run fetches only what is missing.
    Exit 0 when at least one clip is there, 1 when none could be fetched.
    """
    to = _folder(to_arg, "--to")
    if split not in kinetics_data.SPLITS:
        raise ConfigError(unknown_name("split", split, kinetics_data.SPLITS))
    kinetics_data.check_url_template(url_template)
    check_yt_dlp()
    check_writable(to)
    source = kinetics_data.annotations_file(annotations, split, to, _byte_progress(no_progress))
    clips = kinetics_data.select_clips(kinetics_data.read_annotations(source), source, label, split,
                                       select=select, limit=limit)
    to.mkdir(parents=True, exist_ok=True)
    _note(f"{len(clips)} '{clips[0].label}' clips of the {split} split to fetch into '{to}' ({jobs} at a time)")
    results, interrupted = _fetch(clips, to, url_template, jobs, bar=not no_progress and err_console.is_terminal)
    info = {"dataset": "Kinetics-400", "class": clips[0].label, "split": split, "annotations": str(source),
            "url_template": url_template, "select": select, "limit": limit,
            "date": datetime.now(UTC).isoformat(timespec="seconds")}
    manifest = kinetics_data.write_manifest(to, results, info)
    console.print(escape(kinetics_data.summary(results, manifest)), highlight=False, soft_wrap=True)
    if interrupted:
        err_console.print("interrupted")
        raise typer.Exit(130)
    if not any(r.status in ("ok", "skipped") for r in results):
        raise typer.Exit(1)
    typer.echo(f"--set simulator.distractor.path={to}")


def _fetch(clips: list[kinetics_data.Clip], to: Path, url_template: str, jobs: int,
           bar: bool) -> tuple[list[kinetics_data.ClipResult], bool]:
    """:func:`~csdream_cli.data.kinetics.fetch_clips` with a bar of clips (on a terminal) and a line per clip."""
    progress = Progress(TextColumn("clips"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                        console=err_console, disable=not bar)
    task = progress.add_task("clips", total=len(clips))
    done = 0

    def report(result: kinetics_data.ClipResult) -> None:
        nonlocal done
        done += 1
        frames = f", {result.frames} frames" if result.frames is not None else ""
        message = f": {result.message}" if result.message else ""
        progress.console.print(escape(f"[{done}/{len(clips)}] {result.clip.file_name}: {result.status}{frames}"
                                      f"{message}"), highlight=False, soft_wrap=True)
        progress.update(task, advance=1)

    with progress:
        return kinetics_data.fetch_clips(clips, to, url_template, jobs, report)


@data_app.command("list")
@handle_errors
def list_data(
    folder: str = typer.Argument(..., help="a folder of video files, of frame folders, or a DAVIS root"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of lines"),
) -> None:
    """What a data folder holds, and which presets can use it.

    Video files (frames, duration, resolution, fps) and frame folders (frames, resolution), a total,
    and for each preset whose distractor reads such a folder how much of it that preset would use.
    A DAVIS root (holding DAVIS/JPEGImages/480p) stands for its 480p folder.
    """
    inventory = scan(_folder(folder, "FOLDER"))
    if as_json:
        typer.echo(json.dumps(inventory.as_dict(), indent=2))
        return
    for line in _lines(inventory):
        typer.echo(line)


def _lines(inv: Inventory) -> list[str]:
    """The text form of ``csdream data list``."""
    lines = [f"DAVIS root '{inv.given}': its frames are in '{inv.folder}'"] if inv.davis_root else []
    if inv.videos:
        width = min(max(len(v.name) for v in inv.videos), 48)
        lines.append(f"video files in '{inv.folder}' ({len(inv.videos)}):")
        for v in inv.videos:
            if v.frames is None:
                lines.append(f"  {v.name:<{width}}  unreadable by OpenCV")
            else:
                lines.append(f"  {v.name:<{width}}  {v.frames:>6} frames  {v.duration_s or 0:>7.1f} s  "
                             f"{v.width}x{v.height}  {v.fps or 0:g} fps")
    if inv.frame_folders:
        width = min(max(len(f.name) for f in inv.frame_folders), 48)
        lines.append(f"frame folders in '{inv.folder}' ({len(inv.frame_folders)}):")
        lines += [f"  {f.name:<{width}}  {f.frames:>6} frames  {f.width}x{f.height}" for f in inv.frame_folders]
    total = inv.as_dict()["total"]
    parts = []
    if inv.videos:
        parts.append(f"{total['videos']} videos ({total['video_frames']} frames, {total['video_seconds']:.1f} s)")
    if inv.frame_folders:
        parts.append(f"{total['frame_folders']} frame folders ({total['folder_frames']} frames)")
    if not parts:
        return [*lines, f"no video files or frame folders in '{inv.folder}': the kinetics presets read video files "
                        "(searched recursively), the davis presets sub-folders of images"]
    lines.append(f"total: {', '.join(parts)}")
    if inv.presets:
        lines.append(f"presets that can use it (--set simulator.distractor.path={inv.folder}):")
        lines += [f"  {p.preset}: {p.detail}" for p in inv.presets]
    return lines
