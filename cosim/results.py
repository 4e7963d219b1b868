"""Results: a CSV streamed to disk and a JSON summary beside it.

CSV format (FMI Cross-Check style): comma separated, first column ``time``,
then one column per recorded variable named ``"instance.variable [unit]"``
(quoted; ``[unit]`` only when the variable has one), Booleans as 0/1, Reals
written with ``repr`` (shortest round-trip form), so identical runs give
byte-identical files; no time stamps inside.  Rows are written as they come,
so memory stays flat; :class:`CsvWriter` can also keep them in memory when
asked (``keep=True``).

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
        self._file.write(repr(time) + "," + ",".join(map(format_value, values))
                         + "\n" if values else repr(time) + "\n")
        self.rows += 1
        if self._keep:
            self._kept.append((time, tuple(values)))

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
        time = np.array([r[0] for r in self._kept], dtype=float)
        cols = {}
        for i, c in enumerate(self.columns):
            vals = [r[1][i] for r in self._kept]
            cols[c.name] = (np.array(vals, dtype=object) if c.type == "String"
                            else np.array(vals, dtype=float))
        return time, cols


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
