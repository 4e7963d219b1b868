"""Per-call cost of the components on the closed loop's own inputs, interpreted and compiled.

Runs the RPBC topology of an archive (default ``ssp/rpbc_backlash.ssp``) for
``--duration`` seconds from ``components`` alone, as ``cosim.rig.monolithic`` does,
records the arguments of every component call, then replays each call stream
alone and prints the mean cost per call in microseconds; then it times
``cosim.rig.monolithic.simulate_monolithic`` (the no-FMI loop) over the same
duration. Each figure is measured twice, in two fresh processes: with the
interpreted kernels and with the kernels compiled by ``cosim build``'s compile
step (a ``components`` copy with the compiled files beside it, as in an FMU):

    python benchmarks/components_bench.py [ssp] [--duration 2] [--kernels both]

``--save FILE`` also writes the loop's trajectory (``.npz``: time, plant state,
drive efforts, voltages) so that two versions of the components can be compared
(with ``--kernels both``, ``FILE`` gets the suffix ``-interpreted`` / ``-compiled``).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
#: A folder holding a ``components`` copy with compiled kernels, put first on sys.path.
_COMPONENTS_PATH = "COMPONENTS_BENCH_PATH"
if os.environ.get(_COMPONENTS_PATH):
    sys.path.insert(0, os.environ[_COMPONENTS_PATH])

from cosim.rig.monolithic import _build, _sample, parameters_from_ssp  # noqa: E402


def record(parameters, duration, h=5e-4):
    """Run the loop once; return the call streams and the trajectory."""
    gait, hip, thigh, plant, pp, ctrl, clock = _build(parameters)
    from components.plant import initial_state
    n = int(round(duration / h))
    x = initial_state(pp)
    hip.reset(x[0], x[3])
    thigh.reset(x[1], x[4])
    fresh = copy.deepcopy((hip, thigh, ctrl))
    out = plant.outputs(x)
    ref = gait.evaluate(0.0)
    held = _sample(ctrl, ref, hip.outputs(0.0, x[0], x[3]), thigh.outputs(0.0, x[1], x[4]),
                   x, out.Fe)
    u1, u2 = held.u1, held.u2
    calls = {"gait": [], "hip": [], "thigh": [], "plant": [], "rpbc": []}
    traj = np.empty((n + 1, 14))
    traj[0] = (*x, 0.0, 0.0, u1, u2, ref.q1_ref, ref.q2_ref, ref.phase, out.Fe)
    for k in range(n):
        t_next = (k + 1) * h
        calls["gait"].append(t_next)
        ref = gait.evaluate(t_next)
        calls["hip"].append((u1, x[0], x[3], h))
        f1 = hip.step(u1, x[0], x[3], h).effort
        calls["thigh"].append((u2, x[1], x[4], h))
        tau2 = thigh.step(u2, x[1], x[4], h).effort
        calls["plant"].append((x, (f1, tau2), h))
        x = plant.step(x, (f1, tau2), h)
        out = plant.outputs(x)
        if clock.tick(h):
            ho, to = hip.outputs(u1, x[0], x[3]), thigh.outputs(u2, x[1], x[4])
            calls["rpbc"].append(((ref.q1_ref, ref.q2_ref), (ref.q1_ref_dot, ref.q2_ref_dot),
                                  (ref.q1_ref_ddot, ref.q2_ref_ddot),
                                  (ho.x_drive, to.x_drive, x[2]),
                                  (ho.v_drive, to.v_drive, x[5]), out.Fe))
            held = ctrl.sample(*calls["rpbc"][-1])
            u1, u2 = held.u1, held.u2
        traj[k + 1] = (*x, f1, tau2, u1, u2, ref.q1_ref, ref.q2_ref, ref.phase, out.Fe)
    return (gait, fresh[0], fresh[1], plant, fresh[2]), calls, traj


def summary(traj, h=5e-4, after=2.0):
    """Stride figures of a trajectory: a pointwise comparison is meaningless in this
    loop (the backlash limit cycle amplifies round-off), its statistics are not."""
    time_ = h * np.arange(len(traj))
    phase, q3, fe = traj[:, 12], traj[:, 2], traj[:, 13]
    cuts = np.flatnonzero(np.diff(phase) < -0.5) + 1
    ranges, peaks = [], []
    for a, b in zip(cuts[:-1], cuts[1:]):
        if time_[a] >= after:
            ranges.append(np.ptp(q3[a:b]))
            peaks.append(fe[a:b].max())
    late = time_ >= after
    return {"knee_range_deg": float(np.degrees(np.mean(ranges))),
            "peak_fe_N": float(np.mean(peaks)),
            "rms_q1_error_mm": float(1e3 * np.sqrt(np.mean((traj[late, 0] - traj[late, 10]) ** 2))),
            "rms_q2_error_deg": float(np.degrees(np.sqrt(np.mean((traj[late, 1] - traj[late, 11]) ** 2)))),
            "rms_tau2_Nm": float(np.sqrt(np.mean(traj[late, 7] ** 2))),
            "strides": len(ranges)}


def _time(fn, args, star=True):
    """Mean CPU time per call, us (process time: less inflated by other processes' load)."""
    start = time.process_time()
    if star:
        for a in args:
            fn(*a)
    else:
        for a in args:
            fn(a)
    return (time.process_time() - start) / len(args) * 1e6


def replay(objects, calls, repeats=3):
    """Best-of-``repeats`` mean cost per call, us, for each component."""
    gait, hip, thigh, plant, ctrl = objects
    costs = {}
    for _ in range(repeats):
        h, t, c = copy.deepcopy((hip, thigh, ctrl))
        c.reset()
        figures = {
            "gait.evaluate": _time(gait.evaluate, calls["gait"], star=False),
            "hip_drive.step": _time(h.step, calls["hip"]),
            "thigh_drive.step": _time(t.step, calls["thigh"]),
            "plant.step": _time(plant.step, calls["plant"]),
            "plant.outputs": _time(plant.outputs, [c[0] for c in calls["plant"]], star=False),
            "controller.sample": _time(c.sample, calls["rpbc"]),
        }
        for name, value in figures.items():
            costs[name] = min(costs.get(name, math.inf), value)
    return costs


def _measure(args) -> dict:
    """All figures of one process (whichever kernels its ``components`` loads)."""
    from components import kernel_loader
    from cosim.rig.monolithic import simulate_monolithic

    parameters = parameters_from_ssp(args.ssp)
    for item in args.set:
        name, value = item.split("=")
        instance, variable = name.split(".")
        parameters[instance][variable] = float(value)
    start = time.process_time()
    objects, calls, traj = record(parameters, args.duration)
    loop = time.process_time() - start
    if args.save:
        np.savez(args.save, traj=traj)
    steps = len(calls["gait"])
    mono = math.inf
    for _ in range(args.repeats):
        start = time.process_time()
        simulate_monolithic(parameters, stop_time=args.duration)
        mono = min(mono, time.process_time() - start)
    return {"kernels": kernel_loader.IDENTITY, "note": kernel_loader.NOTE,
            "recording_loop_us_per_step": loop / steps * 1e6,
            "monolithic_us_per_step": mono / steps * 1e6, "steps": steps,
            "stride_figures": summary(traj), "per_call_us": replay(objects, calls, args.repeats)}


def _compiled_components(folder: Path) -> Path:
    """``folder/components``: this checkout's sources plus the compiled kernels."""
    from cosim.rig.build import compile_kernels

    kernels = compile_kernels(ROOT / "components")
    if kernels.manifest is None:
        raise SystemExit(f"components_bench: no compiled kernels: {kernels.note}")
    target = folder / "components"
    target.mkdir(parents=True)
    for path in (ROOT / "components").glob("*.py"):
        shutil.copy2(path, target / path.name)
    for name, data in kernels.members.items():
        (target / name).write_bytes(data)
    return folder


def _child(args, kind: str, path: Path | None) -> dict:
    command = [sys.executable, __file__, args.ssp, "--duration", str(args.duration),
               "--repeats", str(args.repeats), "--kernels", kind, "--json"]
    command += [f"--set={item}" for item in args.set]
    if args.save:
        command += ["--save", str(Path(args.save).with_suffix("")) + f"-{kind}.npz"]
    env = dict(os.environ)
    env.pop(_COMPONENTS_PATH, None)
    if path is not None:
        env[_COMPONENTS_PATH] = str(path)
    run = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    return json.loads(run.stdout.splitlines()[-1])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ssp", nargs="?", default=str(ROOT / "ssp" / "rpbc_backlash.ssp"))
    parser.add_argument("--duration", type=float, default=2.0, help="simulated s (2)")
    parser.add_argument("--repeats", type=int, default=3, help="replays, best taken (3)")
    parser.add_argument("--save", default=None, help="write the trajectory to this .npz")
    parser.add_argument("--set", action="append", default=[], metavar="INSTANCE.NAME=VALUE",
                        help="override a parameter, e.g. plant.substep=1.25e-4")
    parser.add_argument("--kernels", choices=("both", "interpreted", "compiled"),
                        default="both", help="which kernels to measure (both)")
    parser.add_argument("--json", action="store_true", help="print one JSON line (internal)")
    args = parser.parse_args(argv)
    if args.json:
        print(json.dumps(_measure(args)))
        return
    kinds = ("interpreted", "compiled") if args.kernels == "both" else (args.kernels,)
    with tempfile.TemporaryDirectory(prefix="components-bench-") as tmp:
        results = {kind: _child(args, kind, _compiled_components(Path(tmp))
                                if kind == "compiled" else None) for kind in kinds}
    steps = next(iter(results.values()))["steps"]
    print(f"{args.ssp}, {args.duration} s simulated ({steps} steps); CPU us per call, best of "
          f"{args.repeats}; kernels: " + ", ".join(r["kernels"] for r in results.values()))
    print(f"  {'':26s}" + "".join(f"{kind:>13s}" for kind in kinds)
          + ("      speed-up" if len(kinds) == 2 else ""))
    rows = [(name, [r["per_call_us"][name] for r in results.values()])
            for name in next(iter(results.values()))["per_call_us"]]
    rows += [("no-FMI loop (monolithic)", [r["monolithic_us_per_step"] for r in results.values()]),
             ("recording loop", [r["recording_loop_us_per_step"] for r in results.values()])]
    for name, values in rows:
        ratio = f"{values[0] / values[1]:13.1f}x" if len(values) == 2 else ""
        print(f"  {name:26s}" + "".join(f"{v:13.2f}" for v in values) + ratio)
    for kind, r in results.items():
        print(f"  stride figures ({kind}): "
              + ", ".join(f"{k} {v:.4g}" for k, v in r["stride_figures"].items()))


if __name__ == "__main__":
    main()
