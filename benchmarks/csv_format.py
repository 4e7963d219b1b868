"""How fast the results CSV's rows are made into text, on the rig's own values.

Not a test (speed goals are benchmarks).  Runs ``ssp/rpbc_backlash.ssp`` once
with the rows kept in memory, cuts them into the writer's blocks of
``stepping.CHUNK_ROWS`` rows and times, in processor time of this process
(the best of ``--repeat`` rounds), two ways of making each block's text:

* ``python``: :func:`prosthesis_rig_cosim.csvformat.block_text` (``map(repr, ...)``
  per column, then joins), the fallback without a C compiler;
* ``c``: :func:`prosthesis_rig_cosim.csvformat.block_bytes` with the C formatter
  (``cosim/_csvtext.c``), where setup.py built it.

Both must give the same bytes (checked).  The writer process formats every row
of a run beside the stepping loop, so its microseconds per row are to be
compared with the loop's per step:

    python benchmarks/csv_format.py [--duration 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from prosthesis_rig_cosim import csvformat, simulate, stepping  # noqa: E402
from prosthesis_rig_cosim.results import pack_block  # noqa: E402
from prosthesis_rig_cosim.rig.artefacts import ensure_built  # noqa: E402


def rig_blocks(duration: float) -> tuple[list, int, int]:
    """The blocks a run of ``duration`` s hands its writer; with the rows and columns."""
    ssp = ensure_built(ROOT / "ssp" / "rpbc_backlash.ssp", report=None)
    result = simulate(ssp, stop_time=duration, output_dir=None)
    if not result.success:
        raise SystemExit(f"csv_format: the run failed: {result.message}")
    times = result.time
    types = tuple(column.type for column in result.columns)
    values = [result[column.name] for column in result.columns]
    blocks = [pack_block(types, times[a:a + stepping.CHUNK_ROWS],
                         [v[a:a + stepping.CHUNK_ROWS] for v in values])
              for a in range(0, len(times), stepping.CHUNK_ROWS)]
    return blocks, len(times), len(values)


def best_time(make, blocks, repeat: int) -> tuple[float, bytes]:
    """The least processor time of `repeat` rounds of ``make`` over every block; the text."""
    best, text = float("inf"), b""
    for _ in range(repeat):
        start = time.process_time()
        text = b"".join(make(block) for block in blocks)
        best = min(best, time.process_time() - start)
    return best, text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s (default 10)")
    parser.add_argument("--repeat", type=int, default=3, help="rounds, the best counts (default 3)")
    args = parser.parse_args(argv)
    blocks, rows, cols = rig_blocks(args.duration)
    print(f"{rows} rows of {cols} columns and the time, in {len(blocks)} "
          f"block{'s' if len(blocks) != 1 else ''}")
    python_s, python_text = best_time(lambda b: csvformat.block_text(b).encode("utf-8"),
                                      blocks, args.repeat)
    print(f"  python  {python_s / rows * 1e6:6.2f} us per row")
    if csvformat.NATIVE is None:
        print("  c       not built here (no C compiler at install)")
        return 0
    c_s, c_text = best_time(csvformat.block_bytes, blocks, args.repeat)
    if c_text != python_text:
        raise SystemExit("csv_format: the C formatter's bytes differ from the Python ones")
    print(f"  c       {c_s / rows * 1e6:6.2f} us per row (the same {len(c_text):,} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
