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
so memory stays flat.  The text is made by :mod:`cosim.csvformat` (column by
column with C loops: ``map(repr, ...)`` over each column, then one join) in
a writer process beside the stepping loop, which only hands it the raw
values; where no process can be started the writer formats in-process, to
the same bytes.  :class:`MemoryStore` keeps the blocks instead when nothing
is to be written.  :func:`read_csv` is the one
reader of such files (and of any CSV with a header line of names).

The JSON summary (``<stem>.json``) holds ``success``, ``complete``,
``message``, the system, the experiment, the parameters applied, package
versions, steps, wall time, the real-time factor and the ``metrics`` of the
run's analysers (:mod:`cosim.analysers`).
"""

from __future__ import annotations

import csv
import json
import math
import pickle
import subprocess
import sys
from array import array
from pathlib import Path

import numpy as np

from .csvformat import HEADER, format_rows, format_value

#: The writer process's script (:mod:`cosim.csvformat` run by file name).
_WRITER_SCRIPT = Path(__file__).with_name("csvformat.py")

__all__ = ["CsvWriter", "MemoryStore", "header_name", "format_value",
           "typed_array", "write_summary", "read_csv", "read_columns", "package_versions",
           "summary_json"]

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


class CsvWriter:
    """Write rows to a CSV file as they come.

    Parameters
    ----------
    path : Path
        The CSV file (its folder is created).
    columns : list of Column
        The recorded variables, in order.
    background : bool
        Format and write in a child process (default), so the caller only
        hands over the values; False, or no process could be started: in this
        process.  The bytes are the same.
    """

    def __init__(self, path, columns, background=True):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self.rows = 0
        self._file = open(self.path, "w", newline="\n", encoding="utf-8")
        head = ['"time"'] + [format_value(header_name(c))
                             for c in self.columns]
        self._file.write(",".join(head) + "\n")
        self._child = _start_writer_process(self._file) if background else None
        self._ready = False

    @property
    def background(self):
        """True while a writer process formats the rows."""
        return self._child is not None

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
        if self._child is not None and not self._ready:
            self._confirm()
        if self._child is None:
            self._file.write(format_rows(
                _scalars(times), [(c.type, _scalars(v))
                                  for c, v in zip(self.columns, columns)]))
        else:
            self._send(("B", _cells(times),
                        [(c.type, _cells(v)) for c, v in zip(self.columns, columns)]))
        self.rows += n

    def flush(self):
        """Flush the file (the writer process has written every row sent when this returns)."""
        if self._child is not None and not self._ready:
            self._confirm()
        if self._child is None:
            self._file.flush()
            return
        self._send(("F",))
        if self._child.stdout.read(1) != b"F":
            self._failed()

    def close(self):
        """Close the file (twice is fine); OSError if the writer process failed."""
        if self._child is not None and not self._ready:
            self._confirm()
        if self._child is not None:
            child, self._child = self._child, None
            try:
                child.stdin.close()
            except OSError:
                pass
            if child.wait() != 0:
                raise OSError(f"{self.path}: {_last_line(child)}")
            child.stdout.close()
            child.stderr.close()
        if not self._file.closed:
            self._file.close()

    def _confirm(self):
        """Wait for the writer process's ready signal; without it, format here."""
        if self._child.stdout.read(1) == b"R":
            self._ready = True
            return
        child, self._child = self._child, None
        child.kill()
        child.wait()
        for stream in (child.stdin, child.stdout, child.stderr):
            stream.close()
        self._file = open(self.path, "a", newline="\n", encoding="utf-8")

    def _send(self, message):
        body = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            self._child.stdin.write(HEADER.pack(len(body)))
            self._child.stdin.write(body)
            self._child.stdin.flush()
        except OSError:
            self._failed()

    def _failed(self):
        child, self._child = self._child, None
        try:
            child.stdin.close()
        except OSError:
            pass
        child.wait()
        raise OSError(f"{self.path}: {_last_line(child)}")


#: Bytes of the pipe to the writer process: a block of rows fits, so handing
#: it over does not wait for the formatting of the one before.
_PIPE_BYTES = 1 << 20


def _start_writer_process(file):
    """The child formatting into `file` (flushed and closed here), or None."""
    if not sys.executable:
        return None
    file.flush()
    try:
        child = subprocess.Popen(
            [sys.executable, "-I", "-S", str(_WRITER_SCRIPT), str(file.name)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    except OSError:
        return None
    file.close()
    try:
        import fcntl
        fcntl.fcntl(child.stdin.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), _PIPE_BYTES)
    except (ImportError, OSError):
        pass  # a smaller pipe only makes the hand-over wait more often
    return child


def _last_line(child):
    text = child.stderr.read().decode("utf-8", "replace").strip()
    return (text.splitlines() or [f"the CSV writer process exited with {child.returncode}"])[-1]


#: array typecode of each numpy (kind, itemsize), for values sent as raw bytes.
_TYPECODES = {}
for _code in "bBhHiIlLqQfd":
    _TYPECODES.setdefault(
        (np.dtype(_code).kind, array(_code).itemsize), _code)
_TYPECODES[("b", 1)] = "B"   # numpy bool: bytes 0 and 1


def _cells(values):
    """A column for the writer process: ``(typecode, bytes)`` of a numeric numpy
    array, else the list of values."""
    if isinstance(values, np.ndarray):
        code = _TYPECODES.get((values.dtype.kind, values.dtype.itemsize))
        if code is not None and values.dtype.isnative:
            return code, np.ascontiguousarray(values).tobytes()
        return values.tolist()
    return list(values)


def _scalars(values):
    return values.tolist() if isinstance(values, np.ndarray) else list(values)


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


def read_columns(path, types=None):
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
    """Versions of the packages a run depends on."""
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


def write_summary(path, summary):
    """Write the JSON summary (sorted keys, non-finite numbers as null)."""
    Path(path).write_text(json.dumps(_clean(summary), indent=2,
                                     sort_keys=True) + "\n", encoding="utf-8")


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
