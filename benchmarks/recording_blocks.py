"""What recording costs the master's loop: the size of its blocks, and the loop against the floor.

Not a test (speed goals are benchmarks).  Each full block of recorded rows is
handed to the writer process (the sink's Python, one pipe write that wakes the
process), so the block size (``stepping.CHUNK_ROWS``) sets how often the loop
pays that fixed cost.  This runs ``ssp/rpbc_backlash.ssp`` in one process, as
sandwiches of three runs: block size A, then B, then A again, and compares each
B run's loop with the mean of the two A runs around it.  The shared host changes
speed within seconds (docs/speed.md), but rarely within one sandwich, so the
median of the sandwiches' ratios measures the code where the ratio of two
medians would measure the host.  The loop is timed from the first to the last
progress call, by ``cosim bench``'s own timing (``master_once``); the hand-overs
(``_Recorder.flush``) are timed too.  Both sizes must give the same CSV bytes
(checked).

With ``--floor`` the sandwiches are a floor run (the exchange's FMI calls alone,
``cosim bench``'s floor), a master run and a floor run, for four masters: every
output recorded with the Sec. 5 metrics (``all``), without the metrics
(``no-metrics``), one column with the metrics (``one-column``) and one column
without them (``one-column-no-metrics``).

    python benchmarks/recording_blocks.py [--a 256] [--b 1024] [--rounds 8] [--duration 10]
    python benchmarks/recording_blocks.py --floor [--rounds 6]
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

from prosthesis_rig_cosim import stepping  # noqa: E402
from prosthesis_rig_cosim.rig.artefacts import ensure_built  # noqa: E402
from prosthesis_rig_cosim.rig.bench import floor_run, master_once  # noqa: E402

#: The communication step of every run (s): the archive's own.
STEP = 0.0005
#: The masters compared with the floor: name -> simulate's keyword arguments.
MASTERS = {
    "all": {},
    "no-metrics": {"default_analysers": False},
    "one-column": {"record": ["plant.q1"]},
    "one-column-no-metrics": {"record": ["plant.q1"], "default_analysers": False},
}


class _HandOverClock:
    """Adds up the wall time of the recorder's hand-overs (``_Recorder.flush``)."""

    def __init__(self):
        self.seconds, self.calls = 0.0, 0
        self._flush = stepping._Recorder.flush

    def __enter__(self):
        flush = self._flush

        def timed(recorder):
            start = time.perf_counter()
            try:
                flush(recorder)
            finally:
                self.seconds += time.perf_counter() - start
                self.calls += 1
        stepping._Recorder.flush = timed
        return self

    def __exit__(self, *exc):
        stepping._Recorder.flush = self._flush


def master_run(ssp: Path, duration: float, folder: Path, rows: int | None = None,
               **options) -> dict:
    """One master run: its loop's wall time (s), its hand-overs' (s, count), the CSV's md5."""
    kept = stepping.CHUNK_ROWS
    stepping.CHUNK_ROWS = rows or kept
    try:
        with _HandOverClock() as clock:
            run = master_once(ssp, duration, STEP, folder, **options)
    finally:
        stepping.CHUNK_ROWS = kept
    return {"loop": run["loop_s"], "hand_overs": clock.seconds, "blocks": clock.calls,
            "md5": hashlib.md5(Path(run["csv"]).read_bytes()).hexdigest()}


def _shown(run: dict) -> str:
    blocks = run["blocks"]
    return (f"{run['loop']:.3f} s ({blocks} hand-over{'s' if blocks != 1 else ''} "
            f"{1e3 * run['hand_overs']:.1f} ms)")


def compare_block_sizes(ssp: Path, args, folder: Path) -> None:
    """Sandwiches A, B, A of block sizes; their median B / A."""
    def run(rows):
        return master_run(ssp, args.duration, folder / str(rows), rows)

    first_a, first_b = run(args.a), run(args.b)   # warm-up, and the bytes
    if first_a["md5"] != first_b["md5"]:
        raise SystemExit("recording_blocks: the two block sizes wrote different CSVs")
    print(f"blocks of {args.a} (A) and {args.b} (B) rows: the same CSV, md5 {first_a['md5']}")
    ratios = []
    for _ in range(args.rounds):
        a1, b, a2 = run(args.a), run(args.b), run(args.a)
        ratios.append(2 * b["loop"] / (a1["loop"] + a2["loop"]))
        print(f"  loop A {_shown(a1)}, B {_shown(b)}, A {_shown(a2)}: B / A {ratios[-1]:.3f}")
    print(f"median B / A over {args.rounds} sandwiches: {statistics.median(ratios):.3f}")


def compare_with_floor(ssp: Path, args, folder: Path) -> None:
    """Sandwiches floor, master, floor for each of :data:`MASTERS`; their medians."""
    def floor():
        return floor_run(ssp, args.duration, STEP)["loop_s"]

    for options in MASTERS.values():   # warm-up
        master_run(ssp, args.duration, folder, **options)
    floor()
    ratios = {name: [] for name in MASTERS}
    for _ in range(args.rounds):
        for name, options in MASTERS.items():
            f1 = floor()
            m = master_run(ssp, args.duration, folder, **options)
            f2 = floor()
            ratios[name].append(2 * m["loop"] / (f1 + f2))
            print(f"  {name}: floor {f1:.3f} s, master {_shown(m)}, floor {f2:.3f} s: "
                  f"master / floor {ratios[name][-1]:.3f}")
    for name, values in ratios.items():
        print(f"median master / floor, {name}: {statistics.median(values):.3f} "
              f"(from {min(values):.3f} to {max(values):.3f} over {args.rounds} sandwiches)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--a", type=int, default=256, help="block size A, rows (default 256)")
    parser.add_argument("--b", type=int, default=1024, help="block size B, rows (default 1024)")
    parser.add_argument("--floor", action="store_true",
                        help="compare masters with the floor instead of two block sizes")
    parser.add_argument("--rounds", type=int, default=8, help="sandwiches (default 8)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s (default 10)")
    args = parser.parse_args(argv)
    if min(args.a, args.b, args.rounds) < 1:
        parser.error("--a, --b and --rounds must be at least 1")
    ssp = ensure_built(ROOT / "ssp" / "rpbc_backlash.ssp", report=None)
    with tempfile.TemporaryDirectory() as work:
        (compare_with_floor if args.floor else compare_block_sizes)(ssp, args, Path(work))
    return 0


if __name__ == "__main__":
    sys.exit(main())
