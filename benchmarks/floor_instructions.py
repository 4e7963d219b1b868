"""Where the floor's instructions go, counted by callgrind: a split that no boot's speed moves.

Not a test (speed goals are benchmarks).  ``cosim bench``'s floor is a C loop
making the master's FMI calls and nothing else; its time varies by a factor of
two from one boot of the development machine to the next.  This script runs
that loop (``cosim.rig.bench.floor_run``) under ``valgrind --tool=callgrind``,
counting only inside the loop, and splits the instructions per step into

* the master's C loop (what is not inside an FMI call);
* pythonfmu's crossing from C into Python and back (what an FMI call costs
  outside the FMU's Python methods), with two of its parts: emptying the log
  queue after every call, and looking the method up by its name;
* the FMUs' Python: the adapters and the components' Python around the kernels;
* the compiled kernels (mypyc's entry points and all they call, libm included).

Instructions are not seconds (a ``sin`` costs more per instruction than a
dictionary lookup), but they are repeatable for the same build, whatever else
the machine does.  Needs valgrind (``callgrind_annotate`` comes with it):

    python benchmarks/floor_instructions.py [ssp] [--duration 1.0] [--interpreted]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

H = 5e-4
#: The function of ``cosim/_loop.c`` that runs the floor: only what it runs is counted.
FLOOR_FUNCTION = "loop_floor"
#: The FMI functions the floor calls (each FMU's binary exports them).
FMI_FUNCTIONS = re.compile(r"fmi2(DoStep|(Set|Get)(Real|Integer|Boolean))$")
#: One line of ``callgrind_annotate``: count, share, ``file:function [object]``.
LINE = re.compile(r"^\s*([\d,]+) \(\s*[\d.]+%\)\s+(.*?)(?: \[[^\]]*\])?$")


def inclusive_costs(annotated: str) -> dict[tuple[str, str], int]:
    """``(file name, function) -> inclusive instructions`` from ``callgrind_annotate``'s text.

    The file is its last path component (``???`` where unknown). The inner
    levels of a recursion (``function'2``) are left out: the outer level's
    inclusive cost holds them already. Functions of the same name in files of
    the same name (the FMUs' identical binaries) are summed.
    """
    costs: dict[tuple[str, str], int] = {}
    for line in annotated.splitlines():
        match = LINE.match(line)
        if not match or ":" not in match.group(2):
            continue
        where, function = match.group(2).split(":", 1)
        if re.search(r"'\d+$", function):
            continue
        key = (Path(where).name, function)
        costs[key] = costs.get(key, 0) + int(match.group(1).replace(",", ""))
    return costs


def _total(annotated: str) -> int:
    match = re.search(r"^\s*([\d,]+) \(100\.0%\)\s+PROGRAM TOTALS", annotated, re.M)
    if match is None:
        raise RuntimeError("callgrind_annotate printed no program total")
    return int(match.group(1).replace(",", ""))


def split(annotated: str, steps: int) -> dict[str, float]:
    """Instructions per step of the floor, by part (see the module docstring).

    The keys ``master``, ``crossing``, ``python`` and ``kernels`` add up to
    ``total``; ``log_queue`` and ``method_lookup`` are parts of ``crossing``.
    """
    costs = inclusive_costs(annotated)
    total = _total(annotated)
    fmi = sum(c for (_, f), c in costs.items() if FMI_FUNCTIONS.match(f))
    # pythonfmu calls every FMU method through PyObject_CallMethod, which calls
    # the bound method it looked up: that call is where the FMU's Python begins
    methods = costs.get(("classobject.c", "method_vectorcall"), 0)
    kernels = sum(c for (_, f), c in costs.items() if f.startswith("CPyPy_"))
    parts = {
        "total": total,
        "master": total - fmi,
        "crossing": fmi - methods,
        "log_queue": sum(c for (_, f), c in costs.items()
                         if f.startswith("PySlaveInstance::clearLogBuffer")),
        "method_lookup": costs.get(("object.c", "PyObject_GetAttrString"), 0),
        "python": methods - kernels,
        "kernels": kernels,
    }
    if not (fmi and methods) or min(parts.values()) < 0:
        raise RuntimeError(f"callgrind's figures do not split as expected: {parts}")
    return {name: count / steps for name, count in parts.items()}


def count(ssp: str, duration: float, work: Path) -> tuple[str, int]:
    """Run the floor under callgrind; ``(callgrind_annotate's text, steps)``."""
    out = work / "callgrind.out"
    child = [sys.executable, __file__, ssp, "--duration", repr(duration), "--child"]
    # a fixed string hash: the dictionaries' probe sequences, hence the count, repeat
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    run = subprocess.run(["valgrind", "--tool=callgrind", f"--toggle-collect={FLOOR_FUNCTION}",
                          f"--callgrind-out-file={out}", *child],
                         capture_output=True, text=True, cwd=work, env=env)
    if run.returncode != 0:
        raise RuntimeError(f"the floor under callgrind failed:\n{run.stdout}\n{run.stderr}")
    steps = int(re.search(r"^steps (\d+)$", run.stdout, re.M).group(1))
    annotated = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100",
                                str(out)], capture_output=True, text=True, check=True).stdout
    return annotated, steps


ROWS = (("master", "the master's C loop"),
        ("crossing", "pythonfmu's crossing, C to Python and back"),
        ("log_queue", "  of which emptying the log queue"),
        ("method_lookup", "  of which the method looked up by name"),
        ("python", "the FMUs' Python (adapters, components)"),
        ("kernels", "the compiled kernels"))


def _report(kind: str, parts: dict[str, float], steps: int) -> None:
    total = parts["total"]
    print(f"{kind}: {steps} steps, {total:,.0f} instructions per step", flush=True)
    for key, label in ROWS:
        print(f"  {label:44s} {parts[key]:9,.0f}  {parts[key] / total * 100:5.1f} %")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ssp", nargs="?", default=str(ROOT / "ssp" / "rpbc_backlash.ssp"))
    parser.add_argument("--duration", type=float, default=1.0,
                        help="simulated seconds at 5e-4 s (default 1.0: 2000 steps)")
    parser.add_argument("--interpreted", action="store_true",
                        help="also count FMUs built as without a C compiler")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:   # runs under valgrind
        from cosim.rig.bench import floor_run

        print(f"steps {floor_run(args.ssp, args.duration, H)['steps']}")
        return 0
    if not (shutil.which("valgrind") and shutil.which("callgrind_annotate")):
        print("floor_instructions: needs valgrind (Debian's package valgrind)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="cosim-floor-instructions-") as work:
        kinds = [("as built", args.ssp)]
        if args.interpreted:
            from cosim.rig.bench import build_interpreted

            kinds.append(("interpreted", str(build_interpreted(args.ssp, work))))
        for kind, ssp in kinds:
            annotated, steps = count(ssp, args.duration, Path(work))
            _report(kind, split(annotated, steps), steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
