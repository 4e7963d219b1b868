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

Rows are written as they come, in blocks (:meth:`CsvWriter.write_block`),
so memory stays flat.  The text is made by :mod:`prosthesis_rig_cosim.csvformat` (column by
column with C loops: ``map(repr, ...)`` over each column, then one join) in a
writer process beside the stepping loop, which only hands it the raw values;
where no process can run the writer formats in-process, to the same bytes.
:class:`MemoryStore` keeps the blocks instead when nothing is to be written.  :func:`read_csv` is the one
reader of such files (and of any CSV with a header line of names).

The JSON summary (``<stem>.json``) holds ``success``, ``complete``,
``message``, the system, the experiment, the parameters applied, package
versions, steps, wall time, the real-time factor and the ``metrics`` of the
run's analysers (:mod:`prosthesis_rig_cosim.analysers`).
"""

from __future__ import annotations

import collections
import csv
import functools
import json
import math
import os
import pickle
import select
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

__all__ = ["CsvWriter", "ResultFiles", "FolderLock", "OutputLocked", "ResultsError", "MemoryStore", "header_name", "format_value",
           "typed_array", "write_summary", "read_csv", "read_columns", "package_versions",
           "summary_json"]

from .csvformat import HEADER, RECORD, block_bytes, format_value
from .ownership import command_pid, lock_owner, process_alive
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


def typed_array(type_, values):
    """`values` as a numpy array of the FMI type's dtype (see :data:`DTYPES`)."""
    if type_ == "String":
        out = np.empty(len(values), dtype=object)
        out[:] = list(values)
        return out
    return np.asarray(values).astype(DTYPES[type_])


#: Seconds the writer waits for its process (a sync, the end of the file)
#: before it ends that process and writes the rows it held here.
PROCESS_TIMEOUT = 10.0

#: Bytes of the pipe to the writer process: a block of rows fits, so handing
#: it over does not wait for the formatting of the one before.
_PIPE_BYTES = 1 << 20

#: The writer process's script (:mod:`prosthesis_rig_cosim.csvformat` run by file name).
_WRITER_SCRIPT = Path(__file__).with_name("csvformat.py")

_INT_TYPES = ("Integer", "Enumeration", "Boolean")


def pack_block(types, times, columns):
    """A block of rows as raw bytes, as :func:`prosthesis_rig_cosim.csvformat.block_bytes` reads it.

    ``(types, times, reals, ints, strings)``: the times and the Real columns
    (column-major) as float64 bytes, the Integer, Enumeration and Boolean
    columns as int64 bytes, the String columns as lists (see
    :meth:`CsvWriter.write_block` for what `columns` may hold).
    """
    n = len(times)
    reals = [c for t, c in zip(types, columns) if t == "Real"]
    ints = [_integers(t, c) for t, c in zip(types, columns) if t in _INT_TYPES]
    strings = [list(c) for t, c in zip(types, columns)
               if t != "Real" and t not in _INT_TYPES]
    return (types, np.asarray(times, dtype=np.float64).tobytes(),
            np.array(reals, dtype=np.float64).reshape(len(reals), n).tobytes(),
            np.array(ints, dtype=np.int64).reshape(len(ints), n).tobytes(),
            strings)


def _integers(type_, values):
    """An Integer column as int64 (``int`` truncates), a Boolean one as 0/1."""
    if type_ == "Boolean":
        if isinstance(values, np.ndarray) and values.dtype.kind in "biuf":
            return (values != 0).astype(np.int64)
        return np.fromiter((1 if v else 0 for v in _scalars(values)),
                           dtype=np.int64, count=len(values))
    return np.asarray(values).astype(np.int64)


def _scalars(values):
    return values.tolist() if isinstance(values, np.ndarray) else values


class CsvWriter:
    """Write rows to a CSV file as they come, whole rows only.

    The text is made in a writer process beside the stepping loop (a row's
    text takes microseconds, ``benchmarks/csv_format.py``, under the GIL that
    pythonfmu FMUs also need): :meth:`write_block` only packs the values into
    raw bytes (:func:`pack_block`) and hands them over through a pipe, and
    the process formats them with :func:`prosthesis_rig_cosim.csvformat.block_bytes`.  Until
    it says it is ready, and where it cannot run (no fork or exec, resource
    limits, an interpreter that cannot run the script), the same function
    formats the same bytes here: the file is the same byte for byte, and no
    error is raised.

    Each block goes to the file in one unbuffered write, by whichever process
    formats it, so the file on disk always ends on a whole row, also when
    this process is ended at once (``os._exit``, SIGKILL: the writer process
    still writes every block it received, then stops).  A write that fails
    part way (a full disk) is cut back to the last whole row and raises
    :class:`ResultsError` (from the write, or from the first
    :meth:`write_block` or :meth:`flush` after the writer process reported
    it).  A writer process lost otherwise (killed, or silent for
    :data:`PROCESS_TIMEOUT` s) is ended, the file cut back to the last block
    it confirmed and the blocks it had not written are formatted here.  The
    writer is thread-safe (:attr:`lock`): the master's watchdog may write the
    last rows and :meth:`seal` the file while the run's thread is stuck in an
    FMU.

    Parameters
    ----------
    path : Path
        The CSV file (its folder is created; an existing file is replaced by
        a new one).
    columns : list of Column
        The recorded variables, in order.
    background : bool
        Format in a writer process where one can run (default); False: always
        in this process.
    """

    def __init__(self, path, columns, background=True):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self.types = tuple(c.type for c in self.columns)
        #: Rows written or handed over (after :meth:`close`: rows in the file).
        self.rows = 0
        self.lock = threading.RLock()
        self._sealed = False
        self._size = 0
        _remove(self.path)   # a new file: an earlier writer process keeps its own
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC,
                           0o666)
        head = ['"time"'] + [format_value(header_name(c))
                             for c in self.columns]
        self._write((",".join(head) + "\n").encode("utf-8"), 0)
        self._process = _WriterProcess.start(self._fd) if background else None

    @property
    def process_id(self):
        """The writer process's pid, None while this process formats the rows."""
        process = self._process
        return process.popen.pid if process is not None else None

    def ready(self, timeout=0.0):
        """True once a writer process takes the blocks (waits up to `timeout` s)."""
        with self.lock:
            try:
                return self._process is not None and self._process.wait_ready(timeout)
            except _Lost:
                self._take_back()
                return False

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
        block = pack_block(self.types, times, columns)
        with self.lock:
            if self._sealed:
                return
            if not self._handed_over(block, n):
                self._write(block_bytes(block), n)

    def _handed_over(self, block, n):
        """Give `block` to the writer process if it is ready; False: not given."""
        process = self._process
        try:
            if process is None or not process.ready():
                return False
        except _Lost:
            self._take_back()
            return False
        try:
            process.send(self.rows, self._size, n, block)
            process.poll()
        except _Lost:   # the block is among the pending ones written here
            self._take_back()
            return True
        self.rows += n
        self._raise_if_failed(process)
        return True

    def _raise_if_failed(self, process):
        """ResultsError once the writer process reported a failed write."""
        if process.error is None:
            return
        self._sealed = True
        self._process = None
        self.rows, self._size = process.rows, process.size
        process.end()
        raise self._error(process.error)

    def _error(self, reason):
        return ResultsError(f"cannot write the results into {self.path.parent}: "
                            f"{reason}")

    def _take_back(self):
        """The writer process is gone: cut the file back to the last block it
        confirmed and write the blocks it had not here."""
        process, self._process = self._process, None
        process.end()
        if not process.sent:
            return
        self.rows, self._size = process.rows, process.size
        self._truncate()
        for _, n, block in process.pending:
            self._write(block_bytes(block), n)

    def _write(self, data, rows):
        data = memoryview(data)
        try:
            while data:
                done = os.write(self._fd, data)
                data = data[done:]
        except OSError as e:
            self._cut_back()
            raise self._error(e.strerror or e) from None
        self._size += len(data.obj)
        self.rows += rows

    def _cut_back(self):
        """Cut the file back to its last whole row and stop writing."""
        self._sealed = True
        try:
            self._truncate()
        except OSError:
            pass

    def _truncate(self):
        """Cut the file to :attr:`_size` bytes and write on from there."""
        os.ftruncate(self._fd, self._size)
        os.lseek(self._fd, self._size, os.SEEK_SET)

    def flush(self):
        """Every row handed over is on disk when this returns (it waits for the
        writer process); ResultsError if the disk refused some."""
        with self.lock:
            process = self._process
            if process is None or not process.sent or self._sealed:
                return
            try:
                process.sync(PROCESS_TIMEOUT)
            except _Lost:
                self._take_back()
                return
            self._raise_if_failed(process)

    def seal(self):
        """Write nothing more (the watchdog's last word; rows so far stay)."""
        self._sealed = True

    def close(self):
        """Close the file (twice is fine): the writer process writes the rows
        it holds and ends; :attr:`rows` is then the file's rows.  A write that
        failed only now leaves the rows before it (no error raised here)."""
        got = self.lock.acquire(timeout=PROCESS_TIMEOUT)
        if not got and self._process is not None:   # a send stuck on a hung process
            self._process.end()
            got = self.lock.acquire(timeout=PROCESS_TIMEOUT)
        try:
            self._sealed = True
            self._end_process()
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None
        finally:
            if got:
                self.lock.release()

    def _end_process(self):
        process = self._process
        if process is None:
            return
        if not process.sent:
            self._process = None
            process.end()
            return
        try:
            process.finish(PROCESS_TIMEOUT)
        except _Lost:
            try:
                self._take_back()
            except ResultsError:
                pass
            return
        self._process = None
        self.rows = process.rows


class _Lost(Exception):
    """The writer process ended (or stopped answering) without reporting a
    failed write: its unconfirmed blocks are to be written here."""


class _WriterProcess:
    """The child formatting blocks into the CSV (:mod:`prosthesis_rig_cosim.csvformat` run
    as a script; see there for the protocol).  :attr:`rows` and :attr:`size`
    are what it confirmed on disk; :attr:`pending` the blocks sent and not yet
    confirmed, ``(rows_before, rows, block)``; :attr:`error` the text of the
    failed write it reported."""

    _SYNC = pickle.dumps(("S",))
    _END = pickle.dumps(("Q",))

    def __init__(self, popen):
        self.popen = popen
        self.to_child = popen.stdin.fileno()
        self.answers = popen.stdout.fileno()
        os.set_blocking(self.answers, False)
        self.records = bytearray()
        self.is_ready = self.sent = self.eof = self.broken = False
        self.rows = self.size = self.synced = self.syncs = 0
        self.pending = collections.deque()
        self.error = None

    @classmethod
    def start(cls, fd):
        """The writer process of the open CSV file `fd`, or None where none can run."""
        if os.name != "posix" or not sys.executable or not _WRITER_SCRIPT.is_file():
            return None
        try:
            popen = subprocess.Popen(
                [sys.executable, "-I", "-S", str(_WRITER_SCRIPT), str(fd)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                pass_fds=(fd,), start_new_session=True)
        except (OSError, ValueError, subprocess.SubprocessError):
            return None
        try:
            import fcntl
            fcntl.fcntl(popen.stdin.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), _PIPE_BYTES)
        except OSError:
            pass  # a smaller pipe only makes the hand-over wait more often
        return cls(popen)

    def ready(self):
        """True once the process said so (does not wait)."""
        if self.broken:
            raise _Lost()
        if not self.is_ready:
            self.poll()
        return self.is_ready

    def wait_ready(self, timeout):
        """:meth:`ready`, waiting up to `timeout` s."""
        deadline = time.monotonic() + timeout
        while not self.ready() and self._wait(deadline):
            pass
        return self.is_ready

    def send(self, rows, size, n, block):
        """Hand over `n` rows that follow the file's `rows` rows and `size` bytes."""
        if not self.sent:
            self.rows, self.size, self.sent = rows, size, True
        self.pending.append((rows, n, block))
        self._send(pickle.dumps(("B", rows, block), protocol=pickle.HIGHEST_PROTOCOL))

    def sync(self, timeout):
        """Wait until the process has written every block sent (or failed)."""
        self._send(self._SYNC)
        self.syncs += 1
        deadline = time.monotonic() + timeout
        while self.synced < self.syncs and self.error is None:
            if not self._wait(deadline):
                raise _Lost()

    def finish(self, timeout):
        """End the process once it has written every block sent."""
        try:
            self._send(self._END)
        except _Lost:
            if self.error is None:
                raise
        deadline = time.monotonic() + timeout
        while not self.eof:
            if not self._wait(deadline):
                raise _Lost()
        if self.pending and self.error is None:
            raise _Lost()
        self.end()

    def _send(self, body):
        if self.broken:
            raise _Lost()
        try:
            _write_all(self.to_child, HEADER.pack(len(body)))
            _write_all(self.to_child, body)
        except OSError:
            self._drain()
            if self.error is None:
                raise _Lost() from None
        except BaseException:   # interrupted part way: the stream is cut
            self.broken = True
            raise

    def _drain(self):
        """Read the records up to the process's end (it is ending or gone)."""
        deadline = time.monotonic() + PROCESS_TIMEOUT
        while not self.eof and self._wait(deadline, lost_at_eof=False):
            pass

    def _wait(self, deadline, lost_at_eof=True):
        """Read what comes before `deadline`; False if nothing came in time."""
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([self.answers], [], [], left)[0]:
            return False
        self.poll(lost_at_eof)
        return True

    def poll(self, lost_at_eof=True):
        """Take the records that have come (does not wait); _Lost at the
        process's end unless it reported a failed write."""
        while not self.eof:
            try:
                chunk = os.read(self.answers, 1 << 16)
            except BlockingIOError:
                break
            except OSError:
                chunk = b""
            if not chunk:
                self.eof = True
            self.records += chunk
        self._parse()
        if self.eof and self.error is None and lost_at_eof and self.pending:
            raise _Lost()
        if self.eof and not self.is_ready:
            raise _Lost()

    def _parse(self):
        buf, size = self.records, RECORD.size
        while len(buf) >= size:
            kind, a, b = RECORD.unpack_from(buf)
            if kind == b"E":
                if len(buf) < size + b:
                    return
                self.error = bytes(buf[size:size + b]).decode("utf-8", "replace")
                self.rows = a
                self.pending.clear()
                del buf[:size + b]
                continue
            del buf[:size]
            if kind == b"R":
                self.is_ready = True
            elif kind in (b"W", b"S"):
                self.rows, self.size = a, b
                while self.pending and sum(self.pending[0][:2]) <= a:
                    self.pending.popleft()
                self.synced += kind == b"S"

    def end(self):
        """End the process at once (if it still runs) and close the pipes."""
        if self.popen.poll() is None:
            try:
                self.popen.wait(timeout=0 if not self.eof else PROCESS_TIMEOUT)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        for stream in (self.popen.stdin, self.popen.stdout):
            try:
                stream.close()
            except OSError:
                pass


def _write_all(fd, data):
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]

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
    write_text_atomically(path, summary_text(summary))


def write_text_atomically(path, text):
    """Write `text` (UTF-8) to `path` through a temporary file beside it and a rename."""
    write_bytes_atomically(path, text.encode("utf-8"))


def write_bytes_atomically(path, data):
    """Write `data` to `path` through a temporary file beside it (named by process
    and thread, so concurrent writers never share one) and a rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        _write_into(tmp, data)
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

    #: Bytes reserved for the summary (a rig run's summary is ~2 kB).
    SUMMARY_RESERVE = 32 * 1024

    def __init__(self, folder, stem):
        self.folder = Path(folder)
        self.stem = stem
        self.lock = FolderLock(self.folder)
        self.lock_path = self.lock.path
        self.csv_tmp = self.folder / f".{stem}.csv.partial"
        self.json_tmp = self.folder / f".{stem}.json.partial"
        self._committed = threading.Lock()

    def final(self, success):
        """``(csv, json)`` paths the run's files get when it ends."""
        suffix = "" if success else ".failed"
        return (self.folder / f"{self.stem}{suffix}.csv",
                self.folder / f"{self.stem}{suffix}.json")

    def acquire(self):
        """Take the folder's lock and reserve the summary's space."""
        self.lock.acquire()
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
        """Remove the lock (if this run holds it)."""
        self.lock.release()


class FolderLock:
    """One writer at a time per output folder: ``.cosim.lock`` holding the pid.

    :meth:`acquire` creates the lock file atomically (a link of a file that
    already holds the pid); a lock whose process is gone is taken over, a
    live one raises :class:`OutputLocked`.  ``cosim run`` and ``cosim sweep``
    take the same lock, so neither writes into a folder the other is using.

    Parameters
    ----------
    folder : path
    hint : str, optional
        What the message of a refused lock tells the user to do.
    """

    NAME = ".cosim.lock"
    # the pid is the command's (cosim.ownership.command_pid): the one a user would signal

    def __init__(self, folder, hint="choose another --output-dir or --name, "
                 "or wait for that run"):
        self.folder = Path(folder)
        self.path = self.folder / self.NAME
        self.hint = hint
        self.held = False

    def acquire(self):
        """Take the lock (creating the folder); :class:`OutputLocked` if a live process holds it."""
        self.folder.mkdir(parents=True, exist_ok=True)
        mine = self.folder / f"{self.NAME}.{os.getpid()}"
        _write_into(mine, f"{command_pid()}\n".encode())
        try:
            for _ in range(2):
                try:
                    os.link(mine, self.path)   # atomic: fails if taken
                except FileExistsError:
                    owner = lock_owner(self.path)
                    if owner is not None and process_alive(owner):
                        raise OutputLocked(
                            f"output folder {self.folder} is in use by "
                            f"another run (pid {owner}, lock file "
                            f"{self.path}); {self.hint}") from None
                    _remove(self.path)   # its process is gone
                    continue
                self.held = True
                return
            raise OutputLocked(f"cannot lock the output folder {self.folder}: "
                               f"{self.path} keeps coming back")
        finally:
            _remove(mine)

    def release(self):
        """Remove the lock if this object holds it."""
        if self.held:
            self.held = False
            _remove(self.path)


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
