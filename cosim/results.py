"""Results: a CSV streamed to disk (or kept in memory) and a JSON summary.

CSV format, after the FMI Cross-Check rules (Appendix B, "CSV Rules"):
comma separated, no separator at the end of a line, first line the column
names quoted with ``"``, first column ``time``, then one column per recorded
variable; numbers unquoted; Booleans as ``0``/``1``; Integers and
Enumerations as integer literals (never labels); Reals written with ``repr``
(the shortest text that reads back to the same double), so identical runs
give byte-identical files.  Strings, which the rules do not cover, are quoted
with ``"`` and an inner ``"`` doubled (RFC 4180), so the ``csv`` module reads
them back; quoted means text, unquoted means a number.  One deliberate
departure: a column name carries the variable's unit, ``"instance.variable
[unit]"``, when it has one.  No time stamps inside.

Rows are written as they come, in blocks (:meth:`CsvWriter.write_block`,
formatted column by column with C loops: ``map(repr, ...)`` over each
column, then one join), so memory stays flat; :class:`MemoryStore` keeps the
blocks instead when nothing is to be written.  :func:`read_csv` is the one
reader of such files (and of any CSV with a header line of names).

The JSON summary (``<stem>.json``) holds ``success``, ``complete``,
``message``, the system, the experiment, the parameters applied, package
versions, steps, wall time, the real-time factor and the ``metrics`` of the
run's analysers (:mod:`cosim.analysers`).
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import threading
from pathlib import Path

import numpy as np

__all__ = ["CsvWriter", "ResultFiles", "OutputLocked", "ResultsError", "MemoryStore", "header_name", "format_value",
           "typed_array", "write_summary", "read_csv", "read_columns", "package_versions",
           "summary_json"]

from .errors import CosimError, ExperimentError


class ResultsError(CosimError, RuntimeError):
    """The results could not be written (full disk, folder gone, ...)."""


class OutputLocked(ExperimentError):
    """Another live run writes into the same output folder."""


#: numpy dtype of each FMI type in results held in memory.
DTYPES = {"Real": np.float64, "Integer": np.int64, "Enumeration": np.int64,
          "Boolean": np.bool_, "String": object}


def header_name(column):
    """``"instance.variable [unit]"`` for a :class:`~cosim.plan.Column`."""
    return column.name + (f" [{column.unit}]" if column.unit else "")


def format_value(value):
    """Deterministic text of one value (repr for floats, 0/1 for bools)."""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace('"', '""') + '"'
    return str(value)


def typed_array(type_, values):
    """`values` as a numpy array of the FMI type's dtype (see :data:`DTYPES`)."""
    if type_ == "String":
        out = np.empty(len(values), dtype=object)
        out[:] = list(values)
        return out
    return np.asarray(values).astype(DTYPES[type_])


class CsvWriter:
    """Write rows to a CSV file as they come, whole rows only.

    Each block of rows goes to the file in one unbuffered write, so the file
    on disk always ends on a whole row, also when the process is ended at
    once (``os._exit``); a write that fails part way (a full disk) is cut
    back to the last whole row and raises :class:`ResultsError`.  The writer
    is thread-safe (:attr:`lock`): the master's watchdog may write the last
    rows and :meth:`seal` the file while the run's thread is stuck in an FMU.

    Parameters
    ----------
    path : Path
        The CSV file (its folder is created).
    columns : list of Column
        The recorded variables, in order.
    """

    def __init__(self, path, columns):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self.rows = 0
        self.lock = threading.RLock()
        self._sealed = False
        self._size = 0
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC,
                           0o666)
        head = ['"time"'] + [format_value(header_name(c))
                             for c in self.columns]
        self._write(",".join(head) + "\n", 0)

    def write(self, time, values):
        """Write one row; `values` in column order (Python scalars)."""
        self.write_block([time], [[v] for v in values])

    def write_block(self, times, columns):
        """Write rows at `times`; ``columns[i]`` holds column i's values.

        Parameters
        ----------
        times : sequence of float
        columns : list of sequences
            One per recorded column, each as long as `times` (numpy arrays
            or lists; Reals as floats, Integers as ints, Booleans as
            anything true or false, Strings as str).
        """
        n = len(times)
        if not n:
            return
        text = [list(map(repr, _floats(times)))]
        for col, values in zip(self.columns, columns):
            text.append(_format_column(col.type, values))
        self._write("\n".join(map(",".join, zip(*text))) + "\n", n)

    def _write(self, text, rows):
        with self.lock:
            if self._sealed:
                return
            data = memoryview(text.encode("utf-8"))
            try:
                while data:
                    done = os.write(self._fd, data)
                    data = data[done:]
            except OSError as e:
                self._cut_back()
                raise ResultsError(f"cannot write the results into "
                                   f"{self.path.parent}: {e.strerror or e}"
                                   ) from None
            self._size += len(data.obj)
            self.rows += rows

    def _cut_back(self):
        """Cut the file back to its last whole row and stop writing."""
        self._sealed = True
        try:
            os.ftruncate(self._fd, self._size)
            os.lseek(self._fd, self._size, os.SEEK_SET)
        except OSError:
            pass

    def flush(self):
        """Nothing is buffered: every block is on disk once written."""

    def seal(self):
        """Write nothing more (the watchdog's last word; rows so far stay)."""
        with self.lock:
            self._sealed = True

    def close(self):
        """Close the file (twice is fine)."""
        with self.lock:
            self._sealed = True
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None


class MemoryStore:
    """Keep the rows in memory instead of writing them (same interface as
    :class:`CsvWriter`); :meth:`data` gives them as typed arrays."""

    def __init__(self, columns):
        self.columns = list(columns)
        self.rows = 0
        self.path = None
        self._blocks = []

    def write_block(self, times, columns):
        """Keep a copy of the rows at `times` (see :meth:`CsvWriter.write_block`)."""
        if not len(times):
            return
        self._blocks.append((np.array(times, dtype=float),
                             [typed_array(c.type, v)
                              for c, v in zip(self.columns, columns)]))
        self.rows += len(times)

    def flush(self):
        """Nothing to flush."""

    def close(self):
        """Nothing to close."""

    def data(self):
        """``(time, {instance.variable: array})`` of the rows kept."""
        time = np.concatenate([t for t, _ in self._blocks] or [np.zeros(0)])
        cols = {c.name: _concatenate(c.type, [b[i] for _, b in self._blocks])
                for i, c in enumerate(self.columns)}
        return time, cols


def _concatenate(type_, parts):
    return np.concatenate(parts) if parts else typed_array(type_, [])


def _floats(values):
    return values.tolist() if isinstance(values, np.ndarray) else [
        float(v) for v in values]


def _format_column(type_, values):
    """The CSV text of one column's values (see :func:`format_value`)."""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if type_ == "Real":
        return list(map(repr, map(float, values)))
    if type_ == "Boolean":
        return ["1" if v else "0" for v in values]
    if type_ in ("Integer", "Enumeration"):
        return list(map(str, map(int, values)))
    return [format_value(v) for v in values]


def read_csv(path, types=None):
    """Read a results CSV back: ``(time, {instance.variable: array})``.

    The first column is the time, whatever its name; see :func:`read_columns`
    for the format, `types` and the errors.
    """
    columns = read_columns(path, types)
    first = next(iter(columns))
    return columns.pop(first), columns


def read_columns(path, types=None, *, units=None):
    """Read a CSV with a header line of names: ``{name: array}`` in file order.

    The one reader of the CSV files of :class:`CsvWriter` (and of any CSV
    in that format, e.g. FMI Cross-Check files or a user's measurements).
    Names lose a trailing ``" [unit]"``; quoted cells are text, unquoted cells
    numbers; empty lines are skipped.

    Parameters
    ----------
    path : str or Path
    types : dict, optional
        ``name -> FMI type`` ("Real", "Integer", "Boolean", "String", ...):
        those columns get the dtype of :data:`DTYPES`; the others are float
        arrays, or object arrays of str for columns of text.
    units : dict, optional
        Filled with ``name -> unit`` from the header ("" where none is given).

    Raises
    ------
    ValueError
        One line naming the file (and the line): empty file, a row of the
        wrong length, a cell that is not a number in a numeric column.
    """
    path = Path(path)
    with path.open(newline="", encoding="utf-8") as f:
        header = next(csv.reader(f), None)
        if not header:
            raise ValueError(f"{path}: the file is empty; expected a header "
                             "line of column names")
        names = [_strip_unit(h) for h in header]
        if units is not None:
            units.update((n, h.strip()[len(n) + 2:-1] if h.strip() != n else "")
                         for n, h in zip(names, header))
        reader = csv.reader(f, quoting=csv.QUOTE_NONNUMERIC)
        rows = []
        try:
            rows.extend(r for r in reader if r)
        except ValueError as e:
            raise ValueError(f"{path}: line {1 + reader.line_num}: {e}") \
                from None
    for k, row in enumerate(rows):
        if len(row) != len(names):
            raise ValueError(f"{path}: data row {k + 1} has {len(row)} cells; "
                             f"expected {len(names)} like the header")
    types = types or {}
    return {name: _column(path, name, [r[j] for r in rows], types.get(name))
            for j, name in enumerate(names)}


def _strip_unit(name):
    """``"plant.q1 [m]"`` -> ``"plant.q1"``."""
    name = name.strip()
    if name.endswith("]") and " [" in name:
        return name[:name.rindex(" [")]
    return name


def _column(path, name, cells, type_):
    kinds = set(map(type, cells))
    if kinds == {str}:
        return typed_array("String", cells)
    if str in kinds:
        bad = next(k for k, c in enumerate(cells) if isinstance(c, str))
        raise ValueError(f"{path}: column {name!r}, data row {bad + 1}: "
                         f"{cells[bad]!r} is not a number")
    if type_ in (None, "Real", "String"):
        return np.array(cells, dtype=float)
    return typed_array(type_, cells)


def package_versions():
    """Versions of the packages a run depends on (looked up once per process)."""
    return dict(_package_versions())


@functools.lru_cache(maxsize=None)
def _package_versions():
    import platform
    from importlib import metadata
    out = {"python": platform.python_version()}
    for name in ("fmpy", "pythonfmu", "numpy", "lxml",
                 "prosthesis-rig-cosim"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def summary_json(summary):
    """The summary as JSON holds it: plain types, non-finite numbers as None."""
    return _clean(summary)


def summary_text(summary):
    """The JSON text of a summary (sorted keys, non-finite numbers as null;
    anything JSON cannot hold as its ``str``)."""
    return json.dumps(_clean(summary), indent=2, sort_keys=True,
                      default=str) + "\n"


def write_summary(path, summary):
    """Write the JSON summary atomically: a temporary file beside it, then a rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        _write_into(tmp, summary_text(summary).encode("utf-8"))
        os.replace(tmp, path)
    finally:
        _remove(tmp)


def _write_into(path, data, reuse=False):
    """Write `data` to `path` and sync it; `reuse`: overwrite the file's
    reserved bytes in place (needs no new space), then cut it to size."""
    flags = os.O_WRONLY | os.O_CREAT | (0 if reuse else os.O_TRUNC)
    fd = os.open(path, flags, 0o666)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.ftruncate(fd, len(data))
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove(path):
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


class ResultFiles:
    """The result files of one run in its output folder.

    While the run goes, ``.<stem>.csv.partial`` receives the rows and
    ``.<stem>.json.partial`` holds :data:`SUMMARY_RESERVE` bytes set aside
    at the start, so that the summary can be written on a disk that the
    rows have filled.  :meth:`commit` renames them into place: ``<stem>.csv``
    and ``<stem>.json`` when the run succeeded, else ``<stem>.failed.csv``
    and ``<stem>.failed.json``, so a failed run never replaces the last good
    results (a success removes an older run's ``.failed`` files).  The
    summary is complete in its temporary file before the rename (atomic).

    One run at a time per folder: :meth:`acquire` creates ``.cosim.lock``
    holding the pid; a lock whose process is gone is taken over, a live one
    raises :class:`OutputLocked`.
    """

    LOCK_NAME = ".cosim.lock"
    #: Bytes reserved for the summary (a rig run's summary is ~2 kB).
    SUMMARY_RESERVE = 32 * 1024

    def __init__(self, folder, stem):
        self.folder = Path(folder)
        self.stem = stem
        self.lock_path = self.folder / self.LOCK_NAME
        self.csv_tmp = self.folder / f".{stem}.csv.partial"
        self.json_tmp = self.folder / f".{stem}.json.partial"
        self._locked = False
        self._committed = threading.Lock()

    def final(self, success):
        """``(csv, json)`` paths the run's files get when it ends."""
        suffix = "" if success else ".failed"
        return (self.folder / f"{self.stem}{suffix}.csv",
                self.folder / f"{self.stem}{suffix}.json")

    def acquire(self):
        """Take the folder's lock and reserve the summary's space."""
        self.folder.mkdir(parents=True, exist_ok=True)
        mine = self.folder / f"{self.LOCK_NAME}.{os.getpid()}"
        _write_into(mine, f"{os.getpid()}\n".encode())
        try:
            for _ in range(2):
                try:
                    os.link(mine, self.lock_path)   # atomic: fails if taken
                except FileExistsError:
                    owner = _lock_owner(self.lock_path)
                    if owner is not None and _alive(owner):
                        raise OutputLocked(
                            f"output folder {self.folder} is in use by "
                            f"another run (pid {owner}, lock file "
                            f"{self.lock_path}); choose another --output-dir"
                            " or --name, or wait for that run") from None
                    _remove(self.lock_path)   # its process is gone
                    continue
                self._locked = True
                break
            else:
                raise OutputLocked(f"cannot lock the output folder "
                                   f"{self.folder}: {self.lock_path} keeps "
                                   "coming back")
        finally:
            _remove(mine)
        try:
            _write_into(self.json_tmp, b" " * self.SUMMARY_RESERVE)
        except OSError:   # no room even now: the summary is tried at the end
            _remove(self.json_tmp)

    def commit(self, success, summary_of):
        """Move the files into place; ``summary_of(csv_name, problem)`` gives
        the summary (``problem``: why the files could not go where a success
        puts them, or None).

        Returns ``(csv_path, json_path, problem)``: where the files are (the
        JSON None if it could not be written anywhere) and a one-line problem
        or None.  Only the first call does anything (the watchdog and the
        run's thread may both try); later calls return None.
        """
        if not self._committed.acquire(blocking=False):
            return None
        problem, csv_at = None, self.csv_tmp
        try:
            for ok in ((True, False) if success else (False,)):
                csv_path, json_path = self.final(ok)
                try:
                    text = summary_text(summary_of(csv_path.name, problem))
                    _write_into(self.json_tmp, text.encode("utf-8"),
                                reuse=self.json_tmp.exists())
                    os.replace(csv_at, csv_path)
                    csv_at = csv_path
                    os.replace(self.json_tmp, json_path)
                except OSError as e:
                    problem = (f"cannot write the results {csv_path.name} and "
                               f"{json_path.name} in {self.folder}: "
                               f"{e.strerror or e}")
                    continue
                if ok:
                    for stale in self.final(False):
                        _remove(stale)
                return csv_path, json_path, problem
            _remove(self.json_tmp)
            return csv_at, None, problem
        finally:
            self.release()

    def release(self):
        """Remove the lock (if this run holds it) and the reserved space."""
        if self._locked:
            self._locked = False
            _remove(self.lock_path)


def _lock_owner(path):
    try:
        return int(Path(path).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid):
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _clean(x):
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x
