"""The one deterministic zip writer of the rig's tools (FMUs and SSP archives).

Sorted members, a fixed time stamp and fixed permissions, so the same members
always give the same bytes; the archive is written beside its destination and
renamed into place, so a reader never sees half a file.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

__all__ = ["write_deterministic_zip"]

#: The time stamp of every member (the zip format's earliest date).
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def write_deterministic_zip(path: Path, members: dict[str, bytes]) -> None:
    """Write ``members`` (name -> bytes) as a zip: sorted, fixed dates, atomic replace."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in sorted(members):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, members[name])
    tmp.replace(path)
