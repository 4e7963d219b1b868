"""A content-addressed cache of extracted FMUs, shared by the runs of one user.

Extracting the FMUs of a system is most of a run's set-up (tens of ms for a
few MB, and as much again to remove them afterwards), and the same FMUs run
again and again.  :func:`place_fmu` therefore extracts an FMU once into the
cache, under the SHA-256 of its bytes, and makes the run's folder for it a
symbolic link to that extraction.  The link lives in the run's temporary
folder and goes with it, so a run still sees its FMUs under a path of its own
that is gone after the run, as with a plain extraction; only the files are
shared.

Correctness:

* the key is the hash of the FMU's bytes, so a changed archive (another
  build, an edited FMU) gets its own entry and never an old extraction;
* an entry is extracted into a private folder and renamed into place in one
  step, so concurrent runs either find a complete entry or make their own
  (the loser of a race removes its copy);
* each entry records the size and modification time of every file it
  extracted (bytecode caches aside); an entry whose files no longer match (edited in place, partly
  deleted by a cleaner of old files) is moved aside and extracted again;
* the cache folder must belong to this user and be writable by nobody else
  (an entry is code that runs), and its path must be URI-safe (see
  ``prosthesis_rig_cosim.master.make_workdir``); otherwise, or when it cannot be created, the
  FMU is extracted into the run's folder as before.

Hashing the FMUs of an SSP archive is most of what remains (an archive of 12 MB
takes about 10 ms), so the digest of an FMU extracted from an archive is
remembered in ``digests.json`` under the archive's identity: its device,
inode, size, modification and change times (``os.stat``, nanoseconds) and the
member's name.  Any change of the archive changes its change time, which no
program can set back, and a digest is remembered only of an archive that was
last changed more than :data:`SETTLED_SECONDS` before and is unchanged after
the hashing, so an archive rewritten within one tick of the clock is hashed
again.

What a run derives from an entry's files alone (its model description, read
and checked) can be kept beside them by :func:`remembered`, so that the next run
of the same FMU unpickles it instead of parsing and checking the XML again.

Where: ``COSIM_FMU_CACHE`` names the folder (``off`` extracts every run, as
without a cache), else ``$XDG_CACHE_HOME/cosim/fmus``, else
``~/.cache/cosim/fmus``.  Entries unused for :data:`MAX_IDLE_SECONDS` are
removed when a new one is added, and the least recently used beyond
:data:`MAX_ENTRIES` once they have been idle for :data:`MIN_IDLE_SECONDS`.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import stat
import string
import tempfile
import time
import zipfile
from pathlib import Path

from .results import write_bytes_atomically
from .ssp import extract_ssp

__all__ = ["place_fmu", "cache_root", "remembered", "URI_SAFE", "MAX_ENTRIES"]

#: Characters a folder handed to an FMU may hold in its path (see
#: ``prosthesis_rig_cosim.master.make_workdir``: pythonfmu decodes only ``%20`` of a URI).
URI_SAFE = frozenset(string.ascii_letters + string.digits + "/_.-~ ")
#: Environment variable naming the cache folder, or ``off``.
ENV = "COSIM_FMU_CACHE"
#: Entries kept at most (the least recently used beyond go first).
MAX_ENTRIES = 32
#: An entry unused this long is removed when another is added, s (7 days).
MAX_IDLE_SECONDS = 7 * 24 * 3600.0
#: No entry is removed for the count before it has been unused this long, s: a
#: run needs its FMUs' files from linking them until its instances are made.
MIN_IDLE_SECONDS = 60.0
#: A private folder (an extraction in progress) this old was left by a killed run, s.
STALE_PRIVATE_SECONDS = 3600.0
#: Version of the entry layout, part of the key.
_LAYOUT = b"cosim fmu cache 1\n"
_MANIFEST = "manifest.json"
_CONTENT = "fmu"
#: The remembered digests of FMUs in archives (a file of the cache folder, not an entry).
_MEMO = "digests.json"
#: Digests remembered at most (the oldest go first).
MAX_MEMO = 256
#: An archive changed less than this long ago is hashed, not remembered, s.
SETTLED_SECONDS = 2.0


def cache_root() -> Path | None:
    """The cache folder to use (created if missing), or None for no cache."""
    setting = os.environ.get(ENV, "")
    if setting.lower() in ("off", "0", "no", "false"):
        return None
    if setting:
        root = Path(setting)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = Path(base) / "cosim" / "fmus"
    root = Path(os.path.abspath(root))
    if not set(str(root)) <= URI_SAFE:
        return None
    try:
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
        info = os.lstat(root)
    except OSError:
        return None
    if (not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid()
            or info.st_mode & (stat.S_IWGRP | stat.S_IWOTH) or not os.access(root, os.W_OK)):
        return None
    return root


def _digest(fmu: Path) -> str:
    digest = hashlib.sha256(_LAYOUT)
    with open(fmu, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _identity(archive: Path) -> tuple[str, int] | None:
    """The archive's device, inode, size, modification and change time as a key, and
    its change time (ns); None if unreadable."""
    try:
        info = os.stat(archive)
    except OSError:
        return None
    key = f"{info.st_dev}:{info.st_ino}:{info.st_size}:{info.st_mtime_ns}:{info.st_ctime_ns}"
    return key, info.st_ctime_ns


def _read_memo(root: Path) -> dict:
    try:
        memo = json.loads((root / _MEMO).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return memo if isinstance(memo, dict) else {}


def _remember(root: Path, key: str, digest: str) -> None:
    """Add ``key -> digest`` to the memo (written whole, renamed into place)."""
    memo = _read_memo(root)
    memo.pop(key, None)
    memo[key] = digest
    kept = dict(list(memo.items())[-MAX_MEMO:])
    try:
        write_bytes_atomically(root / _MEMO, json.dumps(kept).encode("utf-8"))
    except OSError:
        pass


def _fmu_digest(fmu: Path, root: Path, origin, written) -> str:
    """The digest of `fmu`.  For an FMU extracted from the member ``origin = (archive,
    name)`` of an SSP archive: remembered for the archive as it is, else computed
    (and remembered once the archive has settled).  ``written()`` makes sure `fmu`
    is on disk before it is read."""
    before = _identity(origin[0]) if origin else None
    key = None if before is None else f"{before[0]}:{origin[1]}"
    known = _read_memo(root).get(key) if key else None
    if isinstance(known, str):
        return known
    written()
    digest = _digest(fmu)
    settled = key is not None and time.time_ns() - before[1] > SETTLED_SECONDS * 1e9
    if settled and _identity(origin[0]) == before:
        _remember(root, key, digest)
    return digest


def _file_list(content: Path) -> list:
    """[relative path, size, mtime_ns] of every regular file under `content`.

    Bytecode caches are left out: Python checks a ``.pyc`` against its source
    itself and may rewrite one (an FMU that ships stale ones), which is no damage.
    """
    files = []
    for folder, _, names in os.walk(content):
        if "__pycache__" in Path(folder).relative_to(content).parts:
            continue
        for name in names:
            path = os.path.join(folder, name)
            info = os.lstat(path)
            if stat.S_ISREG(info.st_mode):
                files.append([os.path.relpath(path, content), info.st_size, info.st_mtime_ns])
    return sorted(files)


def _intact(entry: Path) -> int | None:
    """The uncompressed size its archive declares, for a complete, unchanged entry; else None."""
    try:
        manifest = json.loads((entry / _MANIFEST).read_text(encoding="utf-8"))
        content = entry / _CONTENT
        for relative, size, mtime_ns in manifest["files"]:
            info = os.lstat(content / relative)
            if info.st_size != size or info.st_mtime_ns != mtime_ns:
                return None
        return int(manifest["size"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _discard(path: Path) -> None:
    """Remove `path` after moving it aside (a half-removed entry is never found)."""
    aside = path.with_name(f".trash-{os.getpid()}-{time.monotonic_ns()}")
    try:
        os.rename(path, aside)
    except OSError:
        return
    shutil.rmtree(aside, ignore_errors=True)


def _prune(root: Path, keep: Path) -> None:
    """Remove idle entries (see the module docstring) and stale private folders."""
    now = time.time()
    entries = []
    try:
        names = os.listdir(root)
    except OSError:
        return
    for name in names:
        if name == _MEMO:
            continue
        path = root / name
        try:
            idle = now - os.lstat(path).st_mtime
        except OSError:
            continue
        if name.startswith("."):   # an extraction in progress, or left by a killed run
            if idle > STALE_PRIVATE_SECONDS:
                shutil.rmtree(path, ignore_errors=True)
        elif path != keep:
            entries.append((idle, path))
    entries.sort()
    for rank, (idle, path) in enumerate(entries, start=2):   # rank 1 is `keep`
        if idle > MAX_IDLE_SECONDS or (rank > MAX_ENTRIES and idle > MIN_IDLE_SECONDS):
            _discard(path)


def _extract_entry(fmu: Path, root: Path, entry: Path, budget) -> bool:
    """Extract `fmu` into a private folder and rename it to `entry`; False if not cached."""
    private = Path(tempfile.mkdtemp(prefix=".new-", dir=root))
    try:
        content = private / _CONTENT
        content.mkdir()
        extract_ssp(fmu, content, budget=budget)
        with zipfile.ZipFile(fmu) as archive:   # the size extract_ssp charged
            declared = sum(info.file_size for info in archive.infolist())
        (private / _MANIFEST).write_text(json.dumps(
            {"fmu": str(fmu), "size": declared, "files": _file_list(content)}),
            encoding="utf-8")
        try:
            os.rename(private, entry)
        except OSError:   # another run put the entry in place first
            pass
    finally:
        shutil.rmtree(private, ignore_errors=True)
    _prune(root, entry)
    return _intact(entry) is not None


def place_fmu(fmu, dest, *, budget=None, origin=None, extract=None) -> None:
    """Make the folder `dest` (not existing yet) hold the FMU archive `fmu` extracted.

    From the cache when there is one (`dest` becomes a symbolic link to the
    entry), else by extracting into `dest`.  Extraction errors are those of
    :func:`prosthesis_rig_cosim.ssp.extract_ssp`; `budget` is charged with the extracted
    size in both cases.  `origin`, ``(archive, member name)``, says that `fmu`
    is that member of an SSP archive: its digest is then remembered for the
    archive (see the module docstring).  `extract`, when given, writes the
    file `fmu` (the member, not yet extracted); it is called only when the
    file is read, so never when the cache holds the FMU of a member it knows.
    """
    fmu, dest = Path(fmu), Path(dest)
    written = _once(extract)
    root = cache_root()
    if root is not None:
        try:
            entry = root / _fmu_digest(fmu, root, origin, written)
        except OSError:
            entry = None
        if entry is not None:
            size = _intact(entry)
            if size is None and entry.exists():
                _discard(entry)
            if size is not None and budget is not None:
                budget.take(fmu, size)
            ready = size is not None
            if not ready:
                written()
                ready = _extract_entry(fmu, root, entry, budget)
            budget = None   # charged: the fallback below extracts the same bytes again
            if ready:
                try:
                    os.utime(entry)   # last use, for the pruning
                    os.symlink(entry / _CONTENT, dest, target_is_directory=True)
                    return
                except OSError:
                    pass
    dest.mkdir()
    written()
    extract_ssp(fmu, dest, budget=budget)


def _once(extract):
    """A callable that runs `extract` (if any) the first time it is called; returns None."""
    done = []

    def written():
        if extract is not None and not done:
            extract()
            done.append(True)

    return written


def _entry_of(dest: Path) -> Path | None:
    """The cache entry that the folder `dest` of :func:`place_fmu` links to (None: the
    FMU was extracted in place)."""
    try:
        target = Path(os.readlink(dest))
    except OSError:
        return None
    in_cache = target.name == _CONTENT and target.parent.parent == cache_root()
    return target.parent if in_cache else None


def remembered(dest, name: str, version: str, make):
    """``make()``, kept in the cache entry that `dest` links to (see the module docstring).

    `make` must depend on the entry's files only; `version` names everything
    else its value depends on (the reader's version): a kept value of another
    version is made again.  Outside the cache, or when the kept value cannot be
    read or written, ``make()`` is simply called.  What ``make()`` raises is not kept.
    """
    entry = _entry_of(Path(dest))
    if entry is None:
        return make()
    path = entry / f"{name}.pickle"
    try:
        with open(path, "rb") as handle:
            kept_version, value = pickle.load(handle)
        if kept_version == version:
            return value
    except Exception:  # noqa: BLE001 - missing, truncated or from another Python: make it anew
        pass
    value = make()
    try:
        write_bytes_atomically(path, pickle.dumps((version, value),
                                                  protocol=pickle.HIGHEST_PROTOCOL))
    except (OSError, pickle.PicklingError):
        pass
    return value
