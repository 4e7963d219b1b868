"""The CSV writer: the writer process and the in-process writer give the same bytes.

Every FMI type, as the recorder hands blocks over (strided numpy views, int32
and bool arrays) and as lists of Python scalars, against a reference written
row by row with :func:`prosthesis_rig_cosim.results.format_value`; where no writer process
can run (no fork, no interpreter, one that never answers) and where it is lost
mid-file (killed, hung), the file is the same and no row is lost or repeated.
"""

import errno
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import prosthesis_rig_cosim.results as results
from prosthesis_rig_cosim.plan import Column
from prosthesis_rig_cosim.results import CsvWriter, ResultsError, format_value, header_name, read_csv

COLUMNS = [Column("a", "x", "Real", 0, "m"), Column("a", "flag", "Boolean", 1),
           Column("a", "count", "Integer", 2), Column("a", "mode", "Enumeration", 3),
           Column("a", "y", "Real", 4), Column("a", "label", "String", 5)]

SPECIAL = [0.0, -0.0, 1e-310, 5e-324, 1.7976931348623157e308, float("inf"),
           float("-inf"), float("nan"), 0.1 + 0.2, -1.5, 2.0 ** 53 + 1]
TEXTS = ['a,b', 'say "hi"', '', '1.5', 'two\nlines', 'Grüße ☃']


def _blocks():
    """Blocks as the recorder gives them (views of 2-D blocks) and as lists."""
    rng = np.random.default_rng(16)
    out, t0 = [], 0.0
    for n in (1, 7, 300, 1024, 2, 513):
        times = t0 + np.arange(n) * 5e-4
        t0 = float(times[-1]) + 5e-4
        reals = rng.normal(scale=10.0 ** rng.integers(-300, 300), size=(n, 2))
        reals[:min(n, len(SPECIAL)), 0] = SPECIAL[:n]
        ints = np.empty((n, 3), dtype=np.int32)
        ints[:, 0] = rng.integers(0, 3, size=n)                 # Booleans, 2 is true too
        ints[:, 1] = rng.integers(-2 ** 31, 2 ** 31 - 1, size=n)
        ints[:, 2] = rng.integers(0, 5, size=n)
        ints[:2, 1] = [-2 ** 31, 2 ** 31 - 1][:n]
        labels = [TEXTS[k % len(TEXTS)] + str(k) for k in range(n)]
        out.append((times, [reals[:, 0], ints[:, 0], ints[:, 1], ints[:, 2], reals[:, 1],
                            labels]))
    times = [t0, t0 + 5e-4]
    out.append((times, [[1, 2.5], [True, False], [7, -7], [1, 0], [float("nan"), -0.0],
                        ["x", 'y"']]))
    return out


def _reference(path, blocks):
    """The file as the format's rules give it, one cell at a time."""
    typed = {"Real": float, "Boolean": bool, "Integer": int, "Enumeration": int,
             "String": str}
    lines = [",".join(['"time"'] + [format_value(header_name(c)) for c in COLUMNS])]
    for times, columns in blocks:
        for r, t in enumerate(times):
            cells = [format_value(float(t))]
            cells += [format_value(typed[c.type](values[r].item() if hasattr(values[r], "item")
                                                 else values[r]))
                      for c, values in zip(COLUMNS, columns)]
            lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8", newline="\n")
    return path.read_bytes()


def _write(path, blocks, background=True, between=None):
    writer = CsvWriter(path, COLUMNS, background=background)
    if background:
        assert writer.ready(timeout=60), "the writer process started and said so"
    for k, (times, columns) in enumerate(blocks):
        writer.write_block(times, columns)
        if between:
            between(k, writer)
    return writer


def test_process_and_in_process_writers_give_the_rules_bytes(tmp_path):
    blocks = _blocks()
    expected = _reference(tmp_path / "reference.csv", blocks)
    process = _write(tmp_path / "process.csv", blocks)
    process.write(9.0, [1.0, True, 3, 2, 4.0, "last"])
    process.flush()
    assert process.ready() and process.process_id is not None, "the process wrote every block"
    process.close()
    local = _write(tmp_path / "local.csv", blocks, background=False)
    local.write(9.0, [1.0, True, 3, 2, 4.0, "last"])
    local.close()
    assert local.process_id is None
    last = b'9.0,1.0,1,3,2,4.0,"last"\n'
    assert (tmp_path / "process.csv").read_bytes() == expected + last
    assert (tmp_path / "local.csv").read_bytes() == expected + last
    rows = sum(len(t) for t, _ in blocks) + 1
    assert process.rows == local.rows == rows
    time_, cols = read_csv(tmp_path / "process.csv", types={"a.label": "String"})
    labels = [v for _, columns in blocks for v in columns[5]] + ["last"]
    assert cols["a.label"].tolist() == labels, "the texts read back"


def test_rows_are_on_disk_after_a_flush_without_closing(tmp_path):
    blocks = _blocks()[:3]
    writer = _write(tmp_path / "open.csv", blocks)
    writer.flush()
    expected = _reference(tmp_path / "reference.csv", blocks)
    assert (tmp_path / "open.csv").read_bytes() == expected
    writer.close()
    assert (tmp_path / "open.csv").read_bytes() == expected


def _silent_python(tmp_path):
    script = tmp_path / "silent-python"
    script.write_text("#!/bin/sh\nexec sleep 60\n")
    script.chmod(0o755)
    return str(script)


def _no_fork(*args, **kwargs):
    raise OSError(errno.EAGAIN, "Resource temporarily unavailable")


@pytest.mark.parametrize("case", ["no fork", "no interpreter", "exits at once", "never answers"])
def test_writer_formats_here_where_no_process_can_run(tmp_path, monkeypatch, case):
    if case == "no fork":
        monkeypatch.setattr(results.subprocess, "Popen", _no_fork)
    else:
        monkeypatch.setattr(results.sys, "executable", {
            "no interpreter": "", "exits at once": "/bin/false",
            "never answers": _silent_python(tmp_path)}[case])
    blocks = _blocks()
    writer = CsvWriter(tmp_path / "out.csv", COLUMNS)
    for times, columns in blocks:
        writer.write_block(times, columns)
    writer.flush()
    assert not writer.ready(timeout=0.5 if case == "exits at once" else 0)
    began = time.monotonic()
    writer.close()
    assert time.monotonic() - began < results.PROCESS_TIMEOUT, "a silent process is ended"
    assert (tmp_path / "out.csv").read_bytes() == _reference(tmp_path / "ref.csv", blocks)
    assert writer.rows == sum(len(t) for t, _ in blocks)


def _until_dead(pid):
    """Wait until `pid` has exited (a zombie until its parent reaps it)."""
    for _ in range(6000):
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return
        except FileNotFoundError:
            return
        time.sleep(0.01)
    raise AssertionError(f"process {pid} still runs")


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc")
@pytest.mark.parametrize("when", ["confirmed", "unconfirmed", "mid-write"])
def test_writer_process_killed_midway_loses_and_repeats_no_row(tmp_path, when):
    blocks = _blocks()

    def kill_after_third(k, writer):
        if k == 2:
            if when != "unconfirmed":
                writer.flush()
            os.kill(writer.process_id, signal.SIGKILL)
            _until_dead(writer.process_id)
            if when == "mid-write":   # what a kill in the middle of a block leaves
                with open(writer.path, "a") as f:
                    f.write("0.0123,4.5")

    writer = _write(tmp_path / "out.csv", blocks, between=kill_after_third)
    writer.close()
    assert writer.process_id is None
    assert (tmp_path / "out.csv").read_bytes() == _reference(tmp_path / "ref.csv", blocks)
    assert writer.rows == sum(len(t) for t, _ in blocks)


def test_hung_writer_process_is_ended_and_its_rows_written_here(tmp_path, monkeypatch):
    monkeypatch.setattr(results, "PROCESS_TIMEOUT", 0.5)
    blocks = _blocks()
    stopped = []

    def stop_after_second(k, writer):
        if k == 1:
            stopped.append(writer.process_id)
            os.kill(writer.process_id, signal.SIGSTOP)

    writer = _write(tmp_path / "out.csv", blocks, between=stop_after_second)
    writer.flush()   # no answer in time: the process is ended, its blocks written here
    assert writer.process_id is None
    writer.close()
    assert (tmp_path / "out.csv").read_bytes() == _reference(tmp_path / "ref.csv", blocks)
    with pytest.raises(ProcessLookupError):
        os.kill(stopped[0], 0)


def test_full_disk_in_the_writer_process_cuts_back_to_a_whole_row(tmp_path):
    """A file size limit (the disk full for this file): ResultsError naming the folder."""
    script = textwrap.dedent(f"""
        import resource, signal
        import numpy as np
        from prosthesis_rig_cosim.plan import Column
        from prosthesis_rig_cosim.results import CsvWriter, ResultsError
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))
        cols = [Column("a", "x", "Real", 0), Column("a", "n", "Integer", 1)]
        w = CsvWriter({str(tmp_path / "out" / "big.csv")!r}, cols)
        assert w.ready(timeout=60)
        try:
            for k in range(100):
                t = k * 1000 + np.arange(1000.0)
                w.write_block(t, [t * 0.1, t.astype(np.int32)])
            w.flush()
        except ResultsError as e:
            w.close()
            print(w.rows)
            print(e)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    rows, message = done.stdout.splitlines()
    assert message == f"cannot write the results into {tmp_path / 'out'}: File too large"
    text = (tmp_path / "out" / "big.csv").read_text()
    assert text.endswith("\n") and len(text) <= 100_000
    time_, cols = read_csv(tmp_path / "out" / "big.csv")
    assert len(time_) == int(rows) > 1000
    assert cols["a.n"].tolist() == list(range(len(time_))), "every row whole and right"


def test_hand_over_interrupted_part_way_writes_each_row_once(tmp_path, monkeypatch):
    """A KeyboardInterrupt inside the hand-over cuts the pipe's stream: the
    process is ended and the block it got in part is written here."""
    blocks = _blocks()
    real_write_all, calls = results._write_all, []

    def interrupted_once(fd, data):
        calls.append(len(data))
        if len(calls) == 6:   # the body of the third block (after its length)
            real_write_all(fd, bytes(data)[:len(data) // 2])
            raise KeyboardInterrupt
        real_write_all(fd, data)

    writer = CsvWriter(tmp_path / "out.csv", COLUMNS)
    assert writer.ready(timeout=60)
    monkeypatch.setattr(results, "_write_all", interrupted_once)
    for k, (times, columns) in enumerate(blocks):
        if k == 2:
            with pytest.raises(KeyboardInterrupt):
                writer.write_block(times, columns)
        else:
            writer.write_block(times, columns)
    assert writer.process_id is None
    writer.close()
    assert (tmp_path / "out.csv").read_bytes() == _reference(tmp_path / "ref.csv", blocks)


#: Doubles whose repr is unusual: signed zero, infinities, NaN, subnormals, the extremes,
#: exponent switch-overs and values on the edge of 16 and 17 digits.
_EDGE_REALS = [0.0, -0.0, float("inf"), float("-inf"), float("nan"), 5e-324, -5e-324,
               2.2250738585072014e-308, 1.7976931348623157e308, -1.7976931348623157e308,
               1e16, 9999999999999998.0, 1e-4, 1e-5, 0.1, 1 / 3, 2 / 3, 123456789012345678.0,
               0.30000000000000004, 100.0, 1e22, 1e23, 2.0 ** 52, 2.0 ** -1074 * 3]


def _doubles_to_check(rng):
    """Doubles of every kind, for the C formatter's shortest digits against repr."""
    bits = rng.integers(0, 2 ** 63, 500_000, dtype=np.int64).astype(np.uint64)
    anywhere = bits.view(np.float64)   # every exponent, subnormals included
    chosen = [anywhere[np.isfinite(anywhere)]]
    for low, high in ((-10.0, 10.0), (0.0, 1e-3), (1e14, 1e18)):   # the rig's, and repr's switch-overs
        chosen.append(rng.uniform(low, high, 50_000))
    few_digits = [float(f"{rng.integers(1, 10 ** digits)}e{exponent}")
                  for digits in range(1, 18) for exponent in range(-30, 30, 3)]
    powers = [2.0 ** k for k in range(-1074, 1024)] + [10.0 ** k for k in range(-323, 309)]
    neighbours = [math.nextafter(x, direction) for x in powers for direction in (0.0, math.inf)]
    small = [float(i) for i in range(1, 3000)] + [i * 0.1 for i in range(1, 3000)]
    chosen.append(np.array(few_digits + powers + neighbours + small + _EDGE_REALS))
    every = np.concatenate(chosen)
    return np.concatenate([every, -every])


def test_the_c_formatter_writes_each_doubles_repr():
    """cosim._csvtext's own shortest digits (Ryu, where the compiler has 128-bit
    integers) give repr's text for ~1.4 million doubles: random bit patterns (with
    exact ties, rounded to even), the rig's magnitudes, short decimals, powers of
    2 and 10 and their neighbours, subnormals, the extremes and repr's switch to
    and from an exponent at 1e-4 and 1e16."""
    from prosthesis_rig_cosim import csvformat

    if csvformat.NATIVE is None:
        pytest.skip("cosim._csvtext is not built here (no C compiler at install)")
    from prosthesis_rig_cosim import _csvtext

    values = _doubles_to_check(np.random.default_rng(20261224))
    lines = _csvtext.format_block(b"", values.tobytes(), b"", b"").split(b"\n")
    assert lines[-1] == b"" and len(lines) == len(values) + 1
    wrong = [(x, line) for x, line in zip(values.tolist(), lines) if line != repr(x).encode()]
    assert not wrong, f"{len(wrong)} of {len(values)} differ, e.g. {wrong[:5]}"
    assert _csvtext.SHORTEST in (0, 1)


def test_the_c_formatter_writes_the_bytes_of_the_python_one():
    """cosim._csvtext gives format_rows's bytes for Reals of every magnitude and the
    edge cases of repr, Booleans and 64-bit Integers; where setup.py built it, the
    writer (and the writer process, which loads this file) uses it."""
    from prosthesis_rig_cosim import csvformat

    so = [p for p in os.listdir(os.path.dirname(csvformat.__file__)) if p.startswith("_csvtext.")]
    if not so:
        pytest.skip("cosim._csvtext is not built here (no C compiler at install)")
    assert csvformat.NATIVE is not None
    rng = np.random.default_rng(7)
    n = 2000
    reals = [rng.standard_normal(n) * 10.0 ** rng.integers(-320, 308, n) for _ in range(4)]
    reals.append(np.array((_EDGE_REALS * (n // len(_EDGE_REALS) + 1))[:n]))
    reals.append(rng.integers(-2 ** 53, 2 ** 53, n).astype(float))
    # runs of equal cells (copied from the cell above), and 0.0 next to -0.0 (not equal bits)
    runs = np.repeat(np.array(_EDGE_REALS + [0.0, -0.0, 0.0]), 3)
    reals[2] = np.resize(runs, n)
    others = [rng.integers(0, 2, n), rng.integers(-2 ** 63, 2 ** 63 - 1, n, dtype=np.int64),
              rng.integers(-5, 5, n)]
    types = ("Real", "Boolean", "Real", "Integer", "Real", "Real", "Enumeration", "Real", "Real")
    columns = [reals[0], others[0], reals[1], others[1], reals[2], reals[3], others[2],
               reals[4], reals[5]]
    for rows in (1, 7, n):
        block = results.pack_block(types, rng.random(rows) * 1e3,
                                   [np.asarray(c)[:rows] for c in columns])
        native = csvformat.block_bytes(block)
        assert native == csvformat.block_text(block).encode("utf-8"), rows
    strings = results.pack_block(("Real", "String"), [0.0], [[1.5], ['a "b"']])
    assert csvformat.block_bytes(strings) == b'0.0,1.5,"a ""b"""\n'
