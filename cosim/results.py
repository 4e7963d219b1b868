"""Results: a CSV streamed to disk and a JSON summary beside it.

CSV format (FMI Cross-Check style): comma separated, first column ``time``,
then one column per recorded variable named ``"instance.variable [unit]"``
(quoted; ``[unit]`` only when the variable has one), Booleans as 0/1, Reals
written with ``repr`` (shortest round-trip form), so identical runs give
byte-identical files; no time stamps inside.  Rows are written as they come,
in blocks (:meth:`CsvWriter.write_block`, formatted column by column with C
loops: ``map(repr, ...)`` over each column, then one join), so memory stays
flat; :class:`CsvWriter` can also keep them in memory when asked
(``keep=True``).

The JSON summary (``<stem>.json``) holds ``success``, ``complete``,
``message``, the system, the experiment, the parameters applied, package
versions, steps, wall time, the real-time factor and a ``metrics`` dict that
other tools fill (see ``cosim.master.METRIC_PROVIDERS``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["CsvWriter", "header_name", "format_value", "write_summary",
           "read_csv", "package_versions"]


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


class CsvWriter:
    """Write rows to a CSV file as they come.

    Parameters
    ----------
    path : Path
        The CSV file (its folder is created).
    columns : list of Column
        The recorded variables, in order.
    keep : bool, optional
        Also keep the rows in memory (:meth:`data`).  Default False.
    """

    def __init__(self, path, columns, keep=False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self.rows = 0
        self._keep = keep
        self._kept = []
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
        if self._keep:
            self._kept.append((np.array(times, dtype=float),
                               [np.array(v, dtype=object)
                                if c.type == "String" else
                                np.array(v, dtype=float)
                                for c, v in zip(self.columns, columns)]))

    def flush(self):
        """Flush the file."""
        self._file.flush()

    def close(self):
        """Close the file (twice is fine)."""
        if not self._file.closed:
            self._file.close()

    def data(self):
        """The kept rows: ``(time, {name: array})``; None if not kept."""
        if not self._keep:
            return None
        time = (np.concatenate([t for t, _ in self._kept]) if self._kept
                else np.zeros(0))
        cols = {}
        for i, c in enumerate(self.columns):
            parts = [block[i] for _, block in self._kept]
            kind = object if c.type == "String" else float
            cols[c.name] = (np.concatenate(parts).astype(kind) if parts
                            else np.zeros(0, dtype=kind))
        return time, cols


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


def read_csv(path):
    """Read a results CSV back: ``(time, {instance.variable: array})``."""
    with open(path, encoding="utf-8") as f:
        head = f.readline().rstrip("\n").split(",")
        names = [h.strip('"').split(" [")[0] for h in head]
        rows = [line.rstrip("\n").split(",") for line in f if line.strip()]
    arr = np.array([[float(x) for x in r] for r in rows], dtype=float)
    arr = arr.reshape(len(rows), len(names))
    return arr[:, 0], {n: arr[:, i] for i, n in enumerate(names) if i}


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
