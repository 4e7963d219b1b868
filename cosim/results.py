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
import json
import math
from pathlib import Path

import numpy as np

__all__ = ["CsvWriter", "MemoryStore", "header_name", "format_value",
           "typed_array", "write_summary", "read_csv", "read_columns", "package_versions",
           "summary_json"]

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
    """Write rows to a CSV file as they come.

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
        self._file = open(self.path, "w", newline="\n", encoding="utf-8")
        head = ['"time"'] + [format_value(header_name(c))
                             for c in self.columns]
        self._file.write(",".join(head) + "\n")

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
        self._file.write("\n".join(map(",".join, zip(*text))) + "\n")
        self.rows += n

    def flush(self):
        """Flush the file."""
        self._file.flush()

    def close(self):
        """Close the file (twice is fine)."""
        if not self._file.closed:
            self._file.close()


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
