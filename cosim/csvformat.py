"""The text of the results CSV, and the writer process that formats it off the loop.

The one implementation of the CSV cells (format described in
:mod:`cosim.results`): :func:`format_value` for one value,
:func:`format_rows` for a block of rows (column by column with C loops:
``map(repr, ...)`` over each column, then one join).

:class:`cosim.results.CsvWriter` runs this file as a script in a child
process (``python -I -S csvformat.py CSV``): formatting costs about 16 us per
step of the rig, so it runs beside the stepping loop instead of inside it.
The child needs the standard library only (no numpy, nothing of ``cosim``),
so it starts in milliseconds.  It says ``b"R"`` on its stdout once the file
is open (before that, a parent may still fall back to formatting itself, as
it does where ``sys.executable`` cannot run this script).  Protocol on its stdin: messages of an 8-byte
little-endian length and a pickle; a block is ``("B", times, columns)``
with each column ``(fmi_type, cells)``, where cells are a list or
``(array typecode, bytes)``; ``("F",)`` asks for a flush, answered by one
byte ``b"F"`` on its stdout once the file is flushed.  End of input: the
child closes the file and exits 0; on a failure it prints one line on its
stderr and exits 1.  It ignores SIGINT and SIGTERM: a Ctrl-C in the terminal
reaches the whole process group, and the rows already handed over must still
be written while the parent ends the run cleanly; the child stops at the end
of its input, also when the parent dies.
"""

from __future__ import annotations

import pickle
import signal
import struct
import sys
from array import array

__all__ = ["format_value", "format_column", "format_rows", "HEADER", "cells_of"]

#: Size of a message's length prefix (little-endian unsigned 64-bit).
HEADER = struct.Struct("<Q")


def format_value(value):
    """Deterministic text of one value (repr for floats, 0/1 for bools)."""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace('"', '""') + '"'
    return str(value)


def format_column(type_, values):
    """The CSV text of one column's values, a list of Python scalars."""
    if type_ == "Real":
        return list(map(repr, map(float, values)))
    if type_ == "Boolean":
        return ["1" if v else "0" for v in values]
    if type_ in ("Integer", "Enumeration"):
        return list(map(str, map(int, values)))
    return [format_value(v) for v in values]


def format_rows(times, columns):
    """The CSV lines (each ending with a newline) of rows at `times`.

    ``times`` a list of floats; ``columns`` a list of ``(fmi_type, values)``.
    """
    text = [list(map(repr, map(float, times)))]
    text.extend(format_column(type_, values) for type_, values in columns)
    return "\n".join(map(",".join, zip(*text))) + "\n"


def cells_of(message_cells):
    """The values of a column as sent: a list, or ``(typecode, bytes)`` of an array."""
    if isinstance(message_cells, tuple):
        code, raw = message_cells
        values = array(code)
        values.frombytes(raw)
        return values.tolist()
    return message_cells


def _read_exactly(stream, n):
    data = stream.read(n)
    return data if data is not None and len(data) == n else None


def _serve(path):
    """The child: append the blocks it is sent to the CSV at `path`."""
    source, answer = sys.stdin.buffer, sys.stdout.buffer
    with open(path, "a", newline="\n", encoding="utf-8") as out:
        answer.write(b"R")   # ready: the parent may hand over rows
        answer.flush()
        while True:
            head = _read_exactly(source, HEADER.size)
            if head is None:
                return 0
            body = _read_exactly(source, HEADER.unpack(head)[0])
            if body is None:
                raise EOFError("the parent's message ended early")
            message = pickle.loads(body)
            if message[0] == "F":
                out.flush()
                answer.write(b"F")
                answer.flush()
                continue
            _, times, columns = message
            out.write(format_rows(cells_of(times),
                                  [(t, cells_of(c)) for t, c in columns]))


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        sys.exit(_serve(sys.argv[1]))
    except Exception as e:  # one line for the parent's error
        print(f"csv writer: {type(e).__name__}: {e}", file=sys.stderr)
        sys.exit(1)
