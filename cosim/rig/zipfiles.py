"""The one deterministic zip writer of the rig's tools (FMUs and SSP archives).

Sorted members, a fixed time stamp and fixed permissions, so the same members
always give the same bytes; the archive is written beside its destination and
renamed into place, so a reader never sees half a file.

Text members are deflated.  Binaries (native libraries, Python bytecode) and
nested archives are stored as they are: deflate gains little on them (about a
third of a shared library or a pyc, nothing on an FMU, which is itself
deflated) and every run that extracts them would pay for inflating them again.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

__all__ = ["write_deterministic_zip", "compression_for"]

#: The time stamp of every member (the zip format's earliest date).
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

#: Members stored uncompressed: native libraries, bytecode and archives.
_STORED_SUFFIXES = (".so", ".dll", ".dylib", ".pyd", ".pyc", ".fmu", ".ssp", ".zip")


def compression_for(name: str) -> int:
    """The zip compression of a member: ZIP_STORED for binaries and archives, else ZIP_DEFLATED."""
    return zipfile.ZIP_STORED if name.lower().endswith(_STORED_SUFFIXES) else zipfile.ZIP_DEFLATED


def write_deterministic_zip(path: Path, members: dict[str, bytes]) -> None:
    """Write ``members`` (name -> bytes) as a zip: sorted, fixed dates, atomic replace."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with zipfile.ZipFile(tmp, "w") as archive:
        for name in sorted(members):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = compression_for(name)
            info.external_attr = 0o644 << 16
            archive.writestr(info, members[name])
    tmp.replace(path)
