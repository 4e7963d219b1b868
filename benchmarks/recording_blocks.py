"""What the size of the recording's blocks (``stepping.CHUNK_ROWS``) costs the master's loop.

Not a test (speed goals are benchmarks).  Each full block of recorded rows is
handed to the writer process (the sink's Python, one pipe write that wakes the
process), so the block size sets how often the loop pays that fixed cost.  This
runs ``ssp/rpbc_backlash.ssp`` in one process, as sandwiches of three runs:
block size A, then B, then A again, and compares each B run's loop with the
mean of the two A runs around it.  The shared host changes speed within seconds
(docs/speed.md), but rarely within one sandwich, so the median of the
sandwiches' ratios measures the code where the ratio of two medians would
measure the host.  The loop is timed from the first to the last progress call,
as ``cosim bench`` times the master's.  Both sizes must give the same CSV bytes
(checked).

    python benchmarks/recording_blocks.py [--a 256] [--b 1024] [--rounds 8] [--duration 10]
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from prosthesis_rig_cosim import simulate, stepping  # noqa: E402
from prosthesis_rig_cosim.rig.artefacts import ensure_built  # noqa: E402


def timed_run(ssp: Path, rows: int, duration: float, folder: Path) -> tuple[float, str]:
    """The loop's wall time (s) of one run recording blocks of `rows` rows; the CSV's md5."""
    stepping.CHUNK_ROWS = rows
    marks: list[tuple[int, float]] = []

    def progress(k, total):
        if not marks or k == total:
            marks.append((k, time.perf_counter()))

    result = simulate(ssp, stop_time=duration, output_dir=folder / str(rows),
                      progress=progress)
    if not result.success:
        raise SystemExit(f"recording_blocks: the run failed: {result.message}")
    (k0, t0), (k1, t1) = marks[0], marks[-1]
    loop = (t1 - t0) * result.summary["steps"] / max(k1 - k0, 1)
    return loop, hashlib.md5(result.csv_path.read_bytes()).hexdigest()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--a", type=int, default=256, help="block size A, rows (default 256)")
    parser.add_argument("--b", type=int, default=1024, help="block size B, rows (default 1024)")
    parser.add_argument("--rounds", type=int, default=8, help="sandwiches A, B, A (default 8)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s (default 10)")
    args = parser.parse_args(argv)
    if min(args.a, args.b, args.rounds) < 1:
        parser.error("--a, --b and --rounds must be at least 1")
    ssp = ensure_built(ROOT / "ssp" / "rpbc_backlash.ssp", report=None)
    kept = stepping.CHUNK_ROWS
    try:
        with tempfile.TemporaryDirectory() as work:
            folder = Path(work)
            _, md5_a = timed_run(ssp, args.a, args.duration, folder)   # warm-up, and the bytes
            _, md5_b = timed_run(ssp, args.b, args.duration, folder)
            if md5_a != md5_b:
                raise SystemExit("recording_blocks: the two block sizes wrote different CSVs")
            print(f"blocks of {args.a} (A) and {args.b} (B) rows: the same CSV, md5 {md5_a}")
            ratios = []
            for _ in range(args.rounds):
                a1 = timed_run(ssp, args.a, args.duration, folder)[0]
                b = timed_run(ssp, args.b, args.duration, folder)[0]
                a2 = timed_run(ssp, args.a, args.duration, folder)[0]
                ratios.append(2 * b / (a1 + a2))
                print(f"  loop A {a1:.3f} s, B {b:.3f} s, A {a2:.3f} s: B / A {ratios[-1]:.3f}")
    finally:
        stepping.CHUNK_ROWS = kept
    print(f"median B / A over {args.rounds} sandwiches: {statistics.median(ratios):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
