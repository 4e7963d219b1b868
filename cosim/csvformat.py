"""The text of the results CSV, and the writer process that formats it off the loop.

The one implementation of the CSV cells (the format is described in
:mod:`prosthesis_rig_cosim.results`): :func:`format_value` for one value, :func:`format_rows`
for a block of rows (column by column with C loops: ``map(repr, ...)`` over
each column, then one join).  :func:`block_bytes` makes a block's text with
the C formatter ``prosthesis_rig_cosim._csvtext`` beside this file where setup.py
built it (the same bytes, about ten times faster with its own shortest digits
of a float; ``benchmarks/csv_format.py`` times both; blocks with String
columns and builds without it use :func:`format_rows`).

:class:`prosthesis_rig_cosim.results.CsvWriter` runs this file as a script in a child
process (``python -I -S csvformat.py FD``, the CSV's open file descriptor
inherited): formatting takes microseconds a row, under the GIL the FMUs also
need, so it runs beside the stepping loop instead.  The child
needs the standard library only (no numpy, nothing of ``cosim``), so it starts
in milliseconds.

Protocol.  Parent to child, on its stdin: messages of an 8-byte little-endian
length and a pickle: ``("B", rows_before, block)`` a block of rows (see
:func:`block_text`), ``("S",)`` a sync request, ``("Q",)`` the end.  Child to
parent, on its stdout: records of :data:`RECORD` (a kind byte and two
unsigned 64-bit numbers): ``R`` ready (once the child runs), ``W rows size``
after each block is on disk (the file's rows and bytes so far), ``S rows
size`` the answer to a sync, ``E rows length`` followed by `length` bytes of
the error's text (the child cut the file back to ``rows`` whole rows and
exits 1).  Each block goes to the file in one unbuffered write loop, so the
file always ends on a whole row; a write that fails part way (a full disk) is
cut back to the last whole row.  The child stops at ``Q`` or at the end of
its input (also when the parent dies: every block it received is written),
and ignores SIGINT, SIGTERM and SIGXFSZ (its own session keeps the terminal's
signals away; a file size limit gives ``EFBIG``, reported, not a kill).
"""

from __future__ import annotations

import os
import pickle
import signal
import struct
import sys
from array import array

__all__ = ["format_value", "format_rows", "block_text", "block_bytes", "HEADER", "RECORD",
           "NATIVE"]

#: Size of a message's length prefix (little-endian unsigned 64-bit).
HEADER = struct.Struct("<Q")
#: A record from the child: kind, two numbers.
RECORD = struct.Struct("<cQQ")


def format_value(value):
    """Deterministic text of one value (repr for floats, 0/1 for bools)."""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace('"', '""') + '"'
    return str(value)


def format_rows(types, times, reals, ints, strings):
    """The CSV lines (each ending with a newline) of ``len(times)`` rows.

    Parameters
    ----------
    types : sequence of str
        FMI type of each column, in order.
    times : list of float
    reals : list of float
        The Real columns one after the other (column-major), each
        ``len(times)`` long.
    ints : list of int
        The Integer, Enumeration and Boolean columns, the same way.
    strings : list of lists of str
        The String columns.
    """
    n = len(times)
    text = [list(map(repr, times))]
    r = i = 0
    s = iter(strings)
    for type_ in types:
        if type_ == "Real":
            text.append(list(map(repr, reals[r:r + n])))
            r += n
        elif type_ == "Boolean":
            text.append(["1" if v else "0" for v in ints[i:i + n]])
            i += n
        elif type_ in ("Integer", "Enumeration"):
            text.append(list(map(str, ints[i:i + n])))
            i += n
        else:
            text.append([format_value(v) for v in next(s)])
    return "\n".join(map(",".join, zip(*text))) + "\n"


def block_text(block):
    """The CSV text of a block as the writer process receives it:
    ``(types, times, reals, ints, strings)`` with `times`, `reals` the bytes
    of float64 arrays and `ints` of an int64 array (see :func:`format_rows`)."""
    types, times, reals, ints, strings = block
    return format_rows(types, _values("d", times), _values("d", reals),
                       _values("q", ints), strings)


def _native_format_block():
    """``format_block`` of the C formatter beside this file, or None where it was not built.

    Loaded by file name: the writer process runs this file as a script, without
    the package on its path.
    """
    import importlib.machinery
    import importlib.util

    here = os.path.dirname(os.path.abspath(__file__))
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = os.path.join(here, "_csvtext" + suffix)
        if os.path.isfile(path):
            loader = importlib.machinery.ExtensionFileLoader("prosthesis_rig_cosim._csvtext", path)
            spec = importlib.util.spec_from_file_location(loader.name, path, loader=loader)
            try:
                module = importlib.util.module_from_spec(spec)
                loader.exec_module(module)
            except ImportError:   # built for another Python
                continue
            return module.format_block
    return None


#: The C formatter's ``format_block``, None where it is not built (see :func:`block_bytes`).
NATIVE = _native_format_block()
#: Its code of each column type.
_KINDS = {"Real": "r", "Boolean": "b", "Integer": "i", "Enumeration": "i"}


def block_bytes(block):
    """:func:`block_text` of a block, UTF-8 encoded; with the C formatter where it is
    built and the block has no String column (the same bytes)."""
    types, times, reals, ints, strings = block
    if NATIVE is not None and not strings and times:
        kinds = "".join(_KINDS.get(t, "s") for t in types)
        if "s" not in kinds:
            return NATIVE(kinds.encode("ascii"), times, reals, ints)
    return block_text(block).encode("utf-8")


def _values(code, raw):
    values = array(code)
    values.frombytes(raw)
    return values.tolist()


def _read_exactly(fd, n):
    parts = []
    while n:
        part = os.read(fd, n)
        if not part:
            return None
        parts.append(part)
        n -= len(part)
    return b"".join(parts)


def _write_all(fd, data):
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


class _Child:
    """The writer process: appends the blocks it is sent to the CSV file `fd`."""

    def __init__(self, fd):
        self.fd = fd
        self.answer = sys.stdout.fileno()
        self.rows = 0
        self.size = os.lseek(fd, 0, os.SEEK_END)

    def say(self, kind, a=0, b=0, text=b""):
        """Send a record; once the parent has gone, keep writing without answers."""
        if self.answer is None:
            return
        try:
            _write_all(self.answer, RECORD.pack(kind, a, b) + text)
        except BrokenPipeError:
            self.answer = None

    def serve(self):
        source = sys.stdin.fileno()
        self.say(b"R")
        while True:
            head = _read_exactly(source, HEADER.size)
            if head is None:
                return 0
            body = _read_exactly(source, HEADER.unpack(head)[0])
            if body is None:
                return 0   # the parent died while sending: that block is not whole
            message = pickle.loads(body)
            if message[0] == "Q":
                return 0
            if message[0] == "S":
                self.say(b"S", self.rows, self.size)
                continue
            _, rows_before, block = message
            if not self.write(rows_before, block):
                return 1

    def write(self, rows_before, block):
        """Write one block; False (after the E record) if the disk refused it."""
        data = block_bytes(block)
        self.size = os.lseek(self.fd, 0, os.SEEK_CUR)
        self.rows = rows_before
        try:
            _write_all(self.fd, data)
        except OSError as e:
            try:
                os.ftruncate(self.fd, self.size)
            except OSError:
                pass
            self.fail((e.strerror or str(e)))
            return False
        self.rows += len(block[1]) // 8
        self.size += len(data)
        self.say(b"W", self.rows, self.size)
        return True

    def fail(self, text):
        data = text.encode("utf-8")
        self.say(b"E", self.rows, len(data), data)


def _main(fd):
    for name in ("SIGINT", "SIGTERM", "SIGXFSZ"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)
    child = _Child(fd)
    try:
        return child.serve()
    except Exception as e:  # one line for the parent's error
        child.fail(f"csv writer: {type(e).__name__}: {e}")
        return 1


if __name__ == "__main__":
    # Every block is on disk (unbuffered writes) and every record sent: end at once,
    # without the interpreter's teardown, which the master's run waits for.
    os._exit(_main(int(sys.argv[1])))
