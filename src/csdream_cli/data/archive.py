"""Zip extraction that is never half done, with every member's CRC-32 verified.

:func:`extract_zip` extracts into a temporary ``.csdream-extract-*`` folder inside the target and
renames each top-level entry into place only when every member is out; a corrupt archive (not a
zip, a bad CRC-32, a truncated member) is one line, leaves nothing behind and keeps the archive.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
import zlib
from pathlib import Path

from ..errors import CsdreamError
from .download import ByteProgress, one_line

#: what to do about a corrupt archive that csdream downloaded
REDOWNLOAD = "delete it and re-run to download it again"


def zip_top_level(archive: Path, fix: str = REDOWNLOAD) -> list[str]:
    """The top-level names (files and folders) of a zip archive; :class:`CsdreamError` when it is not one."""
    try:
        with zipfile.ZipFile(archive) as zf:
            return sorted({name.strip("/").split("/")[0] for name in zf.namelist() if name.strip("/")})
    except (zipfile.BadZipFile, EOFError) as exc:
        raise CsdreamError(_corrupt(archive, exc, fix)) from None


def extract_zip(archive: Path, into: Path, progress: ByteProgress, fix: str = REDOWNLOAD) -> list[str]:
    """Extract ``archive`` into ``into``, all or nothing; returns the top-level names moved there.

    Members go to a temporary ``.csdream-extract-*`` folder in ``into`` (their CRC-32 verified as
    they are read); when all are out, each top-level entry is renamed into ``into``. A corrupt
    archive raises :class:`CsdreamError` (ending with ``fix``) and leaves nothing behind; the
    archive is kept.
    """
    tops = zip_top_level(archive, fix)
    clashes = [name for name in tops if (into / name).exists()]
    if clashes:
        raise CsdreamError(f"'{into / clashes[0]}' already exists: move it away (or choose another folder) "
                           f"before extracting '{archive.name}'")
    work = Path(tempfile.mkdtemp(prefix=".csdream-extract-", dir=into))
    try:
        with zipfile.ZipFile(archive) as zf:
            members = zf.infolist()
            progress.start(archive.name, sum(m.file_size for m in members), verb="extracting")
            for member in members:
                zf.extract(member, work)
                progress.advance(member.file_size)
            progress.finish()
        for name in tops:
            os.replace(work / name, into / name)
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
        progress.finish(ok=False)
        raise CsdreamError(_corrupt(archive, exc, fix)) from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return tops


def _corrupt(archive: Path, exc: BaseException, fix: str) -> str:
    return f"archive '{archive}' is corrupt ({one_line(exc)}); nothing was extracted and the archive is kept: {fix}"
