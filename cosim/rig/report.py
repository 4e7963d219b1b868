"""Reproduce the paper's Sec. 5: ``cosim report``.

Runs the six scenarios of ``ssp/scenarios.json`` and the perturbed-plant
experiment of Fig. 4 on the sweep engine (:class:`cosim.sweeps.Engine`: a local
dask cluster of two process workers, each run in a fresh forked process), and
writes into the output folder:

* ``report.json``: ``{"scenarios": {name: metrics}, "perturbed_plant": {...},
  "targets": [...], "timing": {...}}`` with the metrics of
  :class:`cosim.rig.metrics.GaitMetrics` (mm, deg, V, N, fractions);
* ``report.md``: Table 1 side by side with the paper, chatter ratios, the
  targets with pass/fail and the model's limits;
* ``fig4_perturbed_plant.png``, ``fig6``-``fig11`` (tracking, voltages, knee and
  ground force) and ``fig12_backlash_u2.png``, ``lyapunov_rpbc.png``.

Perturbed plant (Fig. 4, Sec. 3.1): RPBC with ideal drives and the nominal
controller; in each seeded draw the plant's masses, inertias, thigh centre of
mass c2, thigh damping b and slide friction f get independent factors
uniform in [0.5, 1.5] (every Theta1/Theta2 entry moves; link lengths and the
contact geometry stay nominal: the paper takes them as measured, and moving
them would move the foot and need re-biasing).  A draw whose mass matrix is
not positive definite on a grid of q2 and q3 is rejected and redrawn.  A draw
is stable if the run completes and the tracking errors in the window stay
below 20 mm and 20 deg.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import time as _time
from pathlib import Path

import numpy as np

from cosim.rig import metrics as _metrics
from cosim.rig.commands import HelpFormatter, interruptible, raise_if_interrupted

__all__ = ["PAPER_TABLE1", "PERTURBED_PARAMETERS", "draw_plant_perturbations",
           "evaluate_targets", "table1_markdown", "run_report", "register"]

#: Table 1 of the paper: rms q1 (mm), rms thigh (deg), chatter u1, u2 (paper's units).
PAPER_TABLE1 = {
    "rpbc_nominal": (1.64, 2.61, 7.39, 22.9),
    "smc_nominal": (1.15, 2.08, 1.69, 2.18),
    "rpbc_offnominal": (1.76, 2.44, 8.67, 21.9),
    "smc_offnominal": (1.03, 1.93, 1.31, 2.16),
}

#: Plant parameters drawn in the Fig. 4 experiment (Theta-relevant, no lengths).
PERTURBED_PARAMETERS = ("m0", "m1", "m2", "m3", "c2", "I2z", "I3z", "Jm", "b", "f")

#: Stability bounds of a perturbed draw: largest error in the window.
STABLE_Q1_MM, STABLE_Q2_DEG = 20.0, 20.0

_LABELS = {
    "rpbc_nominal": "RPBC nominal", "smc_nominal": "IJ-SMC nominal",
    "rpbc_offnominal": "RPBC off-nominal 10 %", "smc_offnominal": "IJ-SMC off-nominal 10 %",
    "rpbc_backlash": "RPBC backlash", "smc_backlash": "IJ-SMC backlash",
}
_SIGNALS = ("gait.q1_ref", "gait.q2_ref", "plant.q1", "plant.q2", "plant.q3", "plant.Fe",
            "thigh_drive.x_drive", "controller.u1", "controller.u2", "hip_drive.u_applied",
            "thigh_drive.u_applied", "controller.s1", "controller.s2", "controller.lyapunov")
#: The scenarios rerun with ideal sensors (``sensors.ideal``), named ``<scenario>_ideal_sensors``.
IDEAL_SENSOR_SCENARIOS = ("rpbc_nominal", "smc_nominal")
#: Start-up interval in which no Fig. 4 draw may saturate u1, s.
STARTUP_S = 1.0


# ---------------------------------------------------------------------------
# Perturbed plant
# ---------------------------------------------------------------------------

def _mass_matrix_ok(params, n_grid: int = 37) -> bool:
    """True if M(q) of ``params`` is positive definite for q2, q3 on a grid."""
    from components.dynamics import mass_matrix

    for q2 in np.linspace(0.0, math.pi, n_grid):
        for q3 in np.linspace(-0.2, 2.0, n_grid):
            if np.linalg.eigvalsh(mass_matrix((0.0, q2, q3), params))[0] <= 0.0:
                return False
    return True


def draw_plant_perturbations(n: int, *, seed: int = 2014, spread: float = 0.5,
                             base=None) -> list[dict]:
    """``n`` seeded plant perturbations as override dicts ``"plant.<name>" -> value``.

    Parameters
    ----------
    n : int
        Number of accepted draws.
    seed : int, optional
        Seed of ``numpy.random.default_rng``.
    spread : float, optional
        Factors are uniform in ``[1 - spread, 1 + spread]``.
    base : PlantParameters, optional
        Nominal values (None: ``components.parameters.NOMINAL_PLANT``).

    Returns
    -------
    list of dict
        Each with the drawn factors under ``"factors"`` and the overrides under
        ``"overrides"``; ``"rejected"`` counts the draws rejected before it
        (mass matrix not positive definite).
    """
    from components.parameters import NOMINAL_PLANT

    base = base or NOMINAL_PLANT
    rng = np.random.default_rng(seed)
    draws, rejected = [], 0
    while len(draws) < n:
        factors = dict(zip(PERTURBED_PARAMETERS,
                           rng.uniform(1 - spread, 1 + spread, len(PERTURBED_PARAMETERS))))
        values = {k: getattr(base, k) * f for k, f in factors.items()}
        if not _mass_matrix_ok(dataclasses.replace(base, **values)):
            rejected += 1
            continue
        draws.append({"factors": factors, "rejected": rejected,
                      "overrides": {f"plant.{k}": v for k, v in values.items()}})
        rejected = 0
    return draws


# ---------------------------------------------------------------------------
# Runs (in worker processes)
# ---------------------------------------------------------------------------

def _entry(job: dict, row: dict) -> dict:
    """A report entry from a sweep engine row: metrics, stability errors, the plotted signals."""
    ok = row["status"] == "ok"
    entry = {"name": job["name"], "success": ok, "message": "run complete" if ok else row["error"],
             "wall_time_s": row["wall_time_s"]}
    from cosim.sweeps import kept_data

    kept = kept_data(row)
    if kept is None or len(kept[0]) < 4:
        return entry
    time, data = kept
    entry["metrics"] = dict(row.get("metrics") or {}) or _metrics.gait_metrics(data, time)
    mask = _metrics.window_mask(time)
    entry["max_err_q1_mm"] = float(np.max(np.abs(data["plant.q1"] - data["gait.q1_ref"])[mask]) * 1e3)
    entry["max_err_q2_deg"] = float(np.degrees(np.max(np.abs(data["plant.q2"]
                                                             - data["gait.q2_ref"])[mask])))
    if "controller.u1" in data:
        early = time < STARTUP_S
        limit = _metrics.DEFAULT_LIMITS["u1"] * (1.0 - 1e-12)
        entry["sat_u1_startup"] = float(np.mean(np.abs(data["controller.u1"][early]) >= limit))
    entry["signals"] = {"time": time, **data} if job.get("keep_signals", True) else None
    return entry


def _run_specs(jobs) -> list:
    """The jobs as sweep engine runs, each recording the plotted signals."""
    from cosim.sweeps import RunSettings, RunSpec

    return [RunSpec(i, job["name"], job["ssp"], job["name"],
                    tuple((job.get("overrides") or {}).items()), 0,
                    RunSettings(stop_time=job.get("stop_time"), record=tuple(
                        s for s in _SIGNALS if job["rpbc"] or s != "controller.lyapunov")))
            for i, job in enumerate(jobs)]


def _jobs(stop_time, draws, folder) -> list[dict]:
    from cosim.rig.systems import load_scenarios

    jobs = [{"name": n, "ssp": str(Path(folder) / f"{n}.ssp"), "stop_time": stop_time,
             "rpbc": n.startswith("rpbc")} for n in load_scenarios()]
    jobs += [{"name": f"{n}_ideal_sensors", "ssp": str(Path(folder) / f"{n}.ssp"),
              "stop_time": stop_time, "overrides": {"sensors.ideal": True},
              "rpbc": n.startswith("rpbc")} for n in IDEAL_SENSOR_SCENARIOS]
    hip = _scenario_hip_offset("rpbc_nominal")
    for i, d in enumerate(draws):
        over = dict(d["overrides"], **({"gait.hip_offset": hip} if hip is not None else {}))
        jobs.append({"name": f"perturbed_{i:02d}", "ssp": str(Path(folder) / "rpbc_nominal.ssp"),
                     "stop_time": stop_time, "overrides": over, "rpbc": True})
    return jobs


def _scenario_hip_offset(name):
    from cosim.rig.systems import load_scenarios

    return load_scenarios().get(name, {}).get("parameters", {}).get("gait.hip_offset")


def _execute(jobs, workers, progress):
    """Run the jobs on the sweep engine (a local dask cluster of ``workers`` processes)."""
    from cosim.sweeps import Engine

    by_name = {job["name"]: job for job in jobs}
    archives = {p: Path(p).read_bytes() for p in {job["ssp"] for job in jobs}}
    results, began = {}, _time.perf_counter()
    with Engine(workers=workers) as engine:
        # said once the workers are up (their start-up is not the runs)
        progress(f"cosim report: {len(jobs)} runs on {workers} workers")
        for k, row in enumerate(engine.map(_run_specs(jobs), archives), 1):
            entry = _entry(by_name[row["run"]], row)
            raise_if_interrupted(entry["message"])
            results[entry["name"]] = entry
            m = entry.get("metrics", {})
            progress(f"[{k}/{len(jobs)}] {entry['name']}: {entry['message']} in "
                     f"{entry['wall_time_s']:.1f} s (q1 {m.get('rms_q1_mm', float('nan')):.2f} mm, "
                     f"thigh {m.get('rms_q2_deg', float('nan')):.2f} deg, peak "
                     f"{m.get('peak_Fe_N', float('nan')):.0f} N); "
                     f"elapsed {_time.perf_counter() - began:.0f} s")
    return results


# ---------------------------------------------------------------------------
# Targets and tables
# ---------------------------------------------------------------------------

def _target(name, value, limit, ok, unit=""):
    return {"target": name, "value": value, "limit": limit, "unit": unit, "pass": bool(ok)}


def evaluate_targets(scenarios: dict, perturbed: dict | None,
                     ideal: dict | None = None) -> list[dict]:
    """The issue's targets as ``{"target", "value", "limit", "unit", "pass"}`` rows.

    Parameters
    ----------
    scenarios : dict
        Metrics per scenario name (``rms_q1_mm``, ``rms_q2_deg``, ``chatter_u2``,
        ``peak_Fe_N``, ``knee_min_deg``, ``knee_max_deg``).
    perturbed : dict or None
        ``{"draws", "stable", "saturated_u1_startup"}`` of the Fig. 4 experiment.
    ideal : dict or None
        Metrics of :data:`IDEAL_SENSOR_SCENARIOS` run with ideal sensors.
    """
    rows = []
    for name, (q1, q2, _, _) in PAPER_TABLE1.items():
        m = scenarios[name]
        rows.append(_target(f"{_LABELS[name]}: rms q1 <= Table 1", m["rms_q1_mm"], q1,
                            m["rms_q1_mm"] <= q1, "mm"))
        rows.append(_target(f"{_LABELS[name]}: rms thigh <= Table 1", m["rms_q2_deg"], q2,
                            m["rms_q2_deg"] <= q2, "deg"))
    for ctrl in ("rpbc", "smc"):
        m, (q1, q2, _, _) = scenarios[f"{ctrl}_backlash"], PAPER_TABLE1[f"{ctrl}_nominal"]
        for key, lim, unit in (("rms_q1_mm", 1.5 * q1, "mm"), ("rms_q2_deg", 1.5 * q2, "deg")):
            rows.append(_target(f"{_LABELS[ctrl + '_backlash']}: {key} <= 1.5 x nominal row",
                                m[key], lim, m[key] <= lim, unit))
    rn, sn = scenarios["rpbc_nominal"], scenarios["smc_nominal"]
    r1 = rn["chatter_u1"] / sn["chatter_u1"]
    rows.append(_target("nominal: RPBC / IJ-SMC u1 chatter in 3 .. 6.6 (rig 4.4)", r1,
                        [3.0, 6.6], 3.0 <= r1 <= 6.6))
    rb, sb = scenarios["rpbc_backlash"]["chatter_u2"], scenarios["smc_backlash"]["chatter_u2"]
    rows.append(_target("backlash: RPBC / IJ-SMC u2 chatter >= 5 (rig 10.5)", rb / sb, 5.0,
                        rb / sb >= 5.0))
    rr = rb / rn["chatter_u2"]
    rows.append(_target("backlash raises RPBC u2 chatter >= 1.5x", rr, 1.5, rr >= 1.5))
    sr = sb / sn["chatter_u2"]
    rows.append(_target("backlash changes IJ-SMC u2 chatter < 10 %", abs(sr - 1), 0.10,
                        abs(sr - 1) < 0.10))
    if ideal:
        ri = ideal["rpbc_nominal"]["chatter_u2"] / ideal["smc_nominal"]["chatter_u2"]
        rows.append(_target("ideal sensors, no backlash: RPBC / IJ-SMC u2 chatter <= 1.5", ri,
                            1.5, ri <= 1.5))
    paper_u2 = sn["chatter_u2_paper"] / PAPER_TABLE1["smc_nominal"][3]
    rows.append(_target("IJ-SMC u2 chatter, paper's normalisation, within 2x of 2.18",
                        sn["chatter_u2_paper"], [2.18 / 2, 2.18 * 2], 0.5 <= paper_u2 <= 2.0))
    lo = min(m["knee_min_deg"] for m in scenarios.values())
    hi = [m["knee_max_deg"] for m in scenarios.values()]
    rows.append(_target("knee from 0 (-2 with the compliant stop) to 60 .. 75 deg (all six)",
                        [lo, min(hi), max(hi)], [0.0, 60.0, 75.0],
                        lo >= -2.0 and min(hi) >= 60.0 and max(hi) <= 75.0, "deg"))
    rebound = max(m.get("knee_rebound_deg", math.inf) for m in scenarios.values())
    rows.append(_target("no airborne knee rebound above 3 deg (all six)", rebound, 3.0,
                        rebound <= 3.0, "deg"))
    peaks = [m["peak_Fe_N"] for m in scenarios.values()]
    rows.append(_target("peak vertical ground reaction 1000 N +- 10 % (all six)",
                        [min(peaks), max(peaks)], [900.0, 1100.0],
                        min(peaks) >= 900.0 and max(peaks) <= 1100.0, "N"))
    if perturbed:
        rows.append(_target("plant Theta +-50 %: RPBC stable in every draw",
                            perturbed["stable"], perturbed["draws"],
                            perturbed["stable"] == perturbed["draws"]))
        if "saturated_u1_startup" in perturbed:
            rows.append(_target(f"plant Theta +-50 %: no u1 saturation in the first "
                                f"{STARTUP_S:g} s of any draw", perturbed["saturated_u1_startup"],
                                0, perturbed["saturated_u1_startup"] == 0))
    return rows


def table1_markdown(scenarios: dict) -> str:
    """Table 1 side by side: ours / paper for rms errors; chatter in V and, in the paper's
    normalisation (an interpretation, ``metrics.PAPER_CHATTER_FACTOR``), ours / paper."""
    lines = ["| case | rms q1 (mm) ours / paper | rms thigh (deg) ours / paper | "
             "chatter u1 V; paper norm. ours / paper | chatter u2 V; paper norm. ours / paper |",
             "|---|---|---|---|---|"]
    for name in (*PAPER_TABLE1, "rpbc_backlash", "smc_backlash"):
        m = scenarios[name]
        q1, q2, c1, c2 = (f"{v:g}" for v in PAPER_TABLE1.get(name, ("-",) * 4)) \
            if name in PAPER_TABLE1 else ("-",) * 4
        label = _LABELS[name] + (f" (link side thigh {m['rms_q2_link_deg']:.2f})"
                                 if name.endswith("backlash") else "")
        lines.append(f"| {label} | {m['rms_q1_mm']:.2f} / {q1} | {m['rms_q2_deg']:.2f} / {q2} | "
                     f"{m['chatter_u1']:.3f}; {m['chatter_u1_paper']:.2f} / {c1} | "
                     f"{m['chatter_u2']:.3f}; {m['chatter_u2_paper']:.2f} / {c2} |")
    return "\n".join(lines)


def _ratio_rows(s: dict) -> list[tuple[str, float, float | None]]:
    p = PAPER_TABLE1
    rows = []
    for cond in ("nominal", "offnominal"):
        r, c = f"rpbc_{cond}", f"smc_{cond}"
        for k, i in (("u1", 2), ("u2", 3)):
            rows.append((f"{cond}: RPBC / IJ-SMC {k} chatter",
                         s[r][f"chatter_{k}"] / s[c][f"chatter_{k}"], p[r][i] / p[c][i]))
    for ctrl in ("rpbc", "smc"):
        n = f"{ctrl}_nominal"
        rows.append((f"{_LABELS[n]}: u2 / u1 chatter", s[n]["chatter_u2"] / s[n]["chatter_u1"],
                     p[n][3] / p[n][2]))
    rows.append(("backlash: RPBC / IJ-SMC u2 chatter",
                 s["rpbc_backlash"]["chatter_u2"] / s["smc_backlash"]["chatter_u2"], None))
    for ctrl in ("rpbc", "smc"):
        rows.append((f"{_LABELS[ctrl + '_nominal'].split()[0]}: u2 chatter backlash / nominal",
                     s[f"{ctrl}_backlash"]["chatter_u2"] / s[f"{ctrl}_nominal"]["chatter_u2"],
                     None))
    return rows


def _perturbed_summary(entries: list[dict], draws: list[dict]) -> dict:
    """Spread of the Fig. 4 draws: min / mean / max of each metric, stability count."""
    stable = [e.get("success") and e.get("max_err_q1_mm", math.inf) < STABLE_Q1_MM
              and e.get("max_err_q2_deg", math.inf) < STABLE_Q2_DEG for e in entries]
    out = {"draws": len(entries), "stable": int(sum(stable)),
           "saturated_u1_startup": int(sum(e.get("sat_u1_startup", 1.0) > 0.0 for e in entries)),
           "failed_runs": {e["name"]: e["message"] for e in entries if "metrics" not in e},
           "rejected_draws": int(sum(d["rejected"] for d in draws)),
           "parameters": list(PERTURBED_PARAMETERS), "factor_range": [0.5, 1.5],
           "stability_bounds": {"max_err_q1_mm": STABLE_Q1_MM, "max_err_q2_deg": STABLE_Q2_DEG},
           "runs": [{"factors": d["factors"], "stable": bool(s), "metrics": e.get("metrics", {}),
                     "max_err_q1_mm": e.get("max_err_q1_mm"),
                     "max_err_q2_deg": e.get("max_err_q2_deg"),
                     "sat_u1_startup": e.get("sat_u1_startup"), "message": e["message"]}
                    for d, e, s in zip(draws, entries, stable)]}
    keys = sorted({k for e in entries for k in e.get("metrics", {})})
    for k in keys:
        vals = np.array([e["metrics"][k] for e in entries if k in e.get("metrics", {})])
        out[k] = {"min": float(vals.min()), "mean": float(vals.mean()), "max": float(vals.max())}
    return out


_LIMITS_TEXT = """\
## Model limits

* **Point-foot contact: the stance is short and late.** With a rigid point foot
  the foot touches the belt only while the leg is nearly vertical (about 28-55 %
  of the cycle, peak near 45-50 %), not the heel strike at 0 % and the ~60 %
  stance of Figs. 7 and 10 (`docs/feasibility.md`, finding 4). The *peak*
  of 1000 N and the knee range are reproduced, the *shape and timing* of the
  ground force are not; that needs a rollover (curved-foot) contact model.
* **Absolute chatter values: an interpretation.** Ours is the rms of the
  10 Hz - 1 kHz band in V over the whole strides of the window; the "paper
  norm." column reads the paper's measure as the rms of the raw FFT magnitudes
  of its 5 s record divided by 5 s, 20.1 times the band rms (docs/metrics.md).
  Ratios stay the primary comparison.
* **Backlash and the sensors are simulated, the rig's other unmodelled effects
  are not**: the encoders' counts and differentiated velocities are in every
  scenario (the ideal-sensor rows show their share); the rig's online tuning
  against parameter errors (Sec. 5.3's second cause of the RPBC's chatter) is
  not.
* **The knee swings back before the late landing**: the extension cushion
  stops the terminal-swing extension near 5 deg, but the point foot lands only
  at about 25 % of the cycle, so the shank swings back under gravity by some
  10-15 deg in the air (`knee_rebound_deg`); on the rig the heel lands at 0 %.
  Biasing the thigh back (`gait.thigh_offset` < 0) to land earlier makes the
  gait multi-stable and the IJ-SMC's thigh error exceed Table 1
  (`docs/model.md`, section 6).
* **The RPBC's u2 chatter with ideal sensors is mostly a 1 kHz burst just
  after toe-off**: the robust term's gain rho12 ||Y2||^2 / eps12 grows with the
  thigh's reference acceleration beyond what the 5e-4 s sampled loop holds,
  for about 25 ms per stride: a trait of the paper's gains at its sample
  period, which a continuous-time simulation would not show
  (`docs/model.md`, section 6).
* **Fig. 4 draws perturb masses, inertias, c2, b and f**, not link lengths
  (measured on the rig; moving them moves the foot and would need re-biasing
  each draw), and they keep the nominal-plant hip bias.
"""


def _markdown(report: dict) -> str:
    s, p = report["scenarios"], report.get("perturbed_plant")
    out = ["# cosim report: Richter & Simon (JDSMC 2014), Sec. 5", "",
           f"Runs of {report['stop_time_s']:g} s at 5e-4 s; metrics over t >= "
           f"{min(_metrics.WINDOW_START, report['stop_time_s'] / 2):g} s (after the 1 s ramp). Thigh errors are motor side "
           "(what the controllers and the rig's encoder read); backlash rows also give the "
           "link side. Chatter = rms of the 10 Hz - 1 kHz band of the applied voltage, V.", "",
           "Reproduce: `cosim calibrate --write` (gait.hip_offset for 1000 N), then "
           f"`cosim report --output-dir DIR --draws {(report.get('perturbed_plant') or {}).get('draws', 0)}`.", "",
           "## Table 1", "", table1_markdown(s), "",
           "## Chatter ratios (ours / paper)", "", "| ratio | ours | paper |", "|---|---|---|"]
    for label, ours, paper in _ratio_rows(s):
        out.append(f"| {label} | {ours:.2f} | {'-' if paper is None else f'{paper:.2f}'} |")
    out += ["", "## All scenarios", "",
            "| case | q1 mm | thigh deg (motor / link) | u1 sat | u2 sat | chatter u1 / u2 V | "
            "peak Fe N | knee deg | hip_offset mm |", "|---|---|---|---|---|---|---|---|---|"]
    for name, m in s.items():
        hip = report["hip_offsets"].get(name)
        out.append(f"| {_LABELS.get(name, name)} | {m['rms_q1_mm']:.2f} | {m['rms_q2_deg']:.2f} / "
                   f"{m['rms_q2_link_deg']:.2f} | {100 * m['sat_u1']:.1f} % | "
                   f"{100 * m['sat_u2']:.1f} % | {m['chatter_u1']:.3f} / {m['chatter_u2']:.3f} | "
                   f"{m['peak_Fe_N']:.0f} | {m['knee_min_deg']:.1f} .. {m['knee_max_deg']:.1f} | "
                   f"{'-' if hip is None else f'{hip * 1e3:.2f}'} |")
    ideal = report.get("ideal_sensors") or {}
    if ideal:
        out += ["", "## Ideal sensors (sensors.ideal = true), no backlash", "",
                "| case | q1 mm | thigh deg | chatter u1 / u2 V |", "|---|---|---|---|"]
        for name, m in ideal.items():
            out.append(f"| {_LABELS[name]} | {m['rms_q1_mm']:.2f} | {m['rms_q2_deg']:.2f} | "
                       f"{m['chatter_u1']:.3f} / {m['chatter_u2']:.3f} |")
    if p:
        out += ["", f"## Plant Theta +-50 % (Fig. 4): {p['draws']} draws, {p['stable']} stable, "
                f"{p['rejected_draws']} rejected (M not positive definite)", "",
                "| metric | min | mean | max |", "|---|---|---|---|"]
        for k in ("rms_q1_mm", "rms_q2_deg", "chatter_u1", "chatter_u2", "peak_Fe_N",
                  "knee_max_deg", "sat_u2"):
            if k in p:
                out.append(f"| {k} | {p[k]['min']:.3f} | {p[k]['mean']:.3f} | {p[k]['max']:.3f} |")
    out += ["", "## Targets", "", "| target | value | limit | result |", "|---|---|---|---|"]
    for t in report["targets"]:
        out.append(f"| {t['target']} | {_fmt(t['value'])} {t['unit']} | {_fmt(t['limit'])} | "
                   f"{'PASS' if t['pass'] else 'FAIL'} |")
    timing = report["timing"]
    out += ["", f"Wall time: {timing['total_s']:.0f} s for {timing['runs']} runs "
            f"({timing['workers']} workers; {timing['mean_run_s']:.1f} s per run).", "",
            _LIMITS_TEXT, "## Figures", ""]
    out += [f"![{f}]({f})" for f in report["figures"]]
    return "\n".join(out) + "\n"


def _fmt(v):
    if isinstance(v, (list, tuple)):
        return " .. ".join(_fmt(x) for x in v)
    return f"{v:.4g}" if isinstance(v, float) else str(v)


# ---------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------

def _window(sig):
    t = sig["time"]
    return t >= _metrics.window_start(t)


def _tracking_figure(sig, title, path, lyapunov=False, envelope=None):
    """Figs. 4, 6, 8, 9, 11: hip and thigh with their references and errors, u1, u2.

    ``envelope``: the signals of every Fig. 4 draw, drawn as a min-max band
    behind ``sig`` (one draw).
    """
    import matplotlib.pyplot as plt

    w = np.ones_like(sig["time"], bool) if lyapunov else _window(sig)  # Fig. 4: whole run
    t = sig["time"][w]
    rows = _tracking_rows(sig)
    n = len(rows) + (1 if lyapunov else 0)
    fig, ax = plt.subplots(n, 1, figsize=(8, 1.8 * n), sharex=True)
    spans = [_tracking_rows(e) for e in envelope or () if len(e["time"]) == len(sig["time"])]
    for i, (a, (label, ylabel, curves, limit)) in enumerate(zip(ax, rows)):
        if spans:
            band = np.array([draw[i][2][-1][1][w] for draw in spans])
            a.fill_between(t, band.min(axis=0), band.max(axis=0), color="b",
                           alpha=0.2, lw=0, label=f"{len(spans)} draws (min-max)")
        for style, values, name in curves:
            a.plot(t, values[w], style, lw=0.8 if style != "k--" else 1.0, label=name)
        if limit is not None:
            a.axhline(limit, color="r", ls=":", label=f"amplifier limit +-{limit:g} V")
            a.axhline(-limit, color="r", ls=":")
        a.set_ylabel(ylabel)
        a.legend(loc="upper right", fontsize=6)
    if lyapunov:
        ax[-1].semilogy(sig["time"], np.maximum(sig["controller.lyapunov"], 1e-12), "b", lw=0.8,
                        label="V_r, Eq. (9)")
        ax[-1].set_ylabel("V_r (J)")
        ax[-1].legend(loc="upper right", fontsize=6)
    ax[-1].set_xlabel("time (s)")
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _tracking_rows(sig):
    """(label, y label, [(style, values, legend)], limit) of each tracking panel; the last
    curve of each panel is the one the Fig. 4 envelope spans."""
    q2v_ref = 90 - np.degrees(sig["gait.q2_ref"])
    q2v = 90 - np.degrees(sig["thigh_drive.x_drive"])
    return [
        ("q1", "hip q1 (mm)", [("k--", sig["gait.q1_ref"] * 1e3, "reference"),
                               ("b", sig["plant.q1"] * 1e3, "q1")], None),
        ("e1", "q1 error (mm)", [("b", (sig["plant.q1"] - sig["gait.q1_ref"]) * 1e3,
                                  "q1 - q1_ref")], None),
        ("q2", "thigh q2v (deg)", [("k--", q2v_ref, "reference"), ("b", q2v, "q2v (motor side)")],
         None),
        ("e2", "q2v error (deg)", [("b", q2v - q2v_ref, "q2v - q2v_ref")], None),
        ("u1", "u1 (V)", [("b", sig["hip_drive.u_applied"], "u1 applied")], 8.0),
        ("u2", "u2 (V)", [("b", sig["thigh_drive.u_applied"], "u2 applied")], 10.0),
    ]


def _knee_figure(sig, title, path):
    """Figs. 7, 10: knee angle and vertical ground reaction."""
    import matplotlib.pyplot as plt

    w = _window(sig)
    t = sig["time"][w]
    fig, ax = plt.subplots(2, 1, figsize=(8, 4.2), sharex=True)
    ax[0].plot(t, np.degrees(sig["plant.q3"][w]), "b", lw=1, label="knee q3")
    ax[0].axhline(0, color="k", lw=0.5, label="extension stop")
    ax[0].axhline(70, color="r", ls=":", label="70 deg (paper's swing peak)")
    ax[0].set_ylabel("knee q3 (deg)")
    ax[1].plot(t, sig["plant.Fe"][w], "b", lw=1, label="F_e")
    ax[1].axhline(1000, color="r", ls=":", label="1000 N bias target")
    ax[1].set_ylabel("vertical GRF (N)")
    ax[1].set_xlabel("time (s)")
    for a in ax:
        a.legend(loc="upper right", fontsize=6)
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _sliding_figure(sig, path):
    """Fig. 5: the IJ-SMC's sliding functions with their boundary layers (Sec. 4)."""
    import matplotlib.pyplot as plt

    from components.ijsmc import IjsmcParameters

    params = IjsmcParameters()
    fig, ax = plt.subplots(2, 1, figsize=(8, 4.2), sharex=True)
    t = sig["time"]
    for a, key, phi, unit in ((ax[0], "controller.s1", params.phi1, "m/s"),
                              (ax[1], "controller.s2", params.phi2, "rad/s")):
        a.plot(t, sig[key], "b", lw=0.6, label=key.split(".")[1])
        a.axhline(phi, color="r", ls=":", label=f"boundary layer +-{phi:.3g} {unit}")
        a.axhline(-phi, color="r", ls=":")
        a.set_ylabel(f"{key.split('.')[1]} ({unit})")
        a.legend(loc="upper right", fontsize=6)
    ax[1].set_xlabel("time (s)")
    ax[0].set_title("Fig. 5: IJ-SMC nominal, sliding functions")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _spectrum_figure(sigs, path):
    """The u2 spectra of the chatter record (whole strides of the window), nominal and backlash."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.6))
    for name, style in (("rpbc_nominal", "b"), ("rpbc_backlash", "r"), ("smc_nominal", "g"),
                        ("smc_backlash", "m")):
        s = sigs.get(name)
        if s is None:
            continue
        u = s["thigh_drive.u_applied"][_metrics.chatter_mask(s["time"])]
        freq = np.fft.rfftfreq(u.size, _metrics.CHATTER_SAMPLE)
        amplitude = 2.0 * np.abs(np.fft.rfft(u)) / u.size
        ax.loglog(freq[1:], amplitude[1:], style, lw=0.5, label=_LABELS[name])
    ax.axvline(_metrics.CHATTER_BAND_LOW, color="k", ls=":", label="chatter band from 10 Hz")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("u2 amplitude (V)")
    ax.set_title("u2 spectra over the whole strides of the window")
    ax.legend(loc="lower left", fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _backlash_figure(sigs, path):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(8, 4.6), sharex=True)
    for a, ctrl, label in ((ax[0], "rpbc", "RPBC"), (ax[1], "smc", "IJ-SMC")):
        for name, style, what in ((f"{ctrl}_nominal", "k", "no backlash"),
                                  (f"{ctrl}_backlash", "r", "thigh backlash")):
            s = sigs[name]
            w = _window(s)
            a.plot(s["time"][w], s["thigh_drive.u_applied"][w], style, lw=0.6, label=what)
        a.set_ylabel(f"{label} u2 (V)")
        a.legend(loc="upper right", fontsize=7)
    ax[1].set_xlabel("time (s)")
    ax[0].set_title("Fig. 12: u2 with and without thigh backlash")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _lyapunov_figure(sig, path):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 2.6))
    ax.semilogy(sig["time"], np.maximum(sig["controller.lyapunov"], 1e-12), "b", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("V_r (J)")
    ax.set_title("RPBC nominal: Lyapunov function of Eq. (9)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _figures(results: dict, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    sig = {n: e["signals"] for n, e in results.items() if e.get("signals")}
    made = []
    draws = [sig[n] for n in sorted(sig) if n.startswith("perturbed_")]
    plan = [("fig4_perturbed_plant.png", "perturbed_00",
             f"Fig. 4: RPBC, plant Theta +-50 % (draw 0 and the envelope of {len(draws)}), "
             "ideal drives", True),
            ("fig6_rpbc_nominal_tracking.png", "rpbc_nominal", "Fig. 6: RPBC nominal", False),
            ("fig8_rpbc_offnominal_tracking.png", "rpbc_offnominal", "Fig. 8: RPBC off-nominal", False),
            ("fig9_smc_nominal_tracking.png", "smc_nominal", "Fig. 9: IJ-SMC nominal", False),
            ("fig11_smc_offnominal_tracking.png", "smc_offnominal", "Fig. 11: IJ-SMC off-nominal", False)]
    for fname, name, title, lyap in plan:
        if name in sig:
            _tracking_figure(sig[name], title, out / fname,
                             lyap and "controller.lyapunov" in sig[name],
                             envelope=draws if name == "perturbed_00" else None)
            made.append(fname)
    if "smc_nominal" in sig and "controller.s1" in sig["smc_nominal"]:
        _sliding_figure(sig["smc_nominal"], out / "fig5_smc_sliding_functions.png")
        made.append("fig5_smc_sliding_functions.png")
    for fname, name, title in (("fig7_rpbc_nominal_knee_grf.png", "rpbc_nominal", "Fig. 7: RPBC nominal"),
                               ("fig10_smc_nominal_knee_grf.png", "smc_nominal", "Fig. 10: IJ-SMC nominal")):
        if name in sig:
            _knee_figure(sig[name], title, out / fname)
            made.append(fname)
    if all(n in sig for n in ("rpbc_nominal", "rpbc_backlash", "smc_nominal", "smc_backlash")):
        _backlash_figure(sig, out / "fig12_backlash_u2.png")
        made.append("fig12_backlash_u2.png")
        _spectrum_figure(sig, out / "u2_spectrum.png")
        made.append("u2_spectrum.png")
    if "rpbc_nominal" in sig and "controller.lyapunov" in sig["rpbc_nominal"]:
        _lyapunov_figure(sig["rpbc_nominal"], out / "lyapunov_rpbc.png")
        made.append("lyapunov_rpbc.png")
    return sorted(made, key=lambda f: int(f[3:].split("_")[0]) if f.startswith("fig") else 99)


# ---------------------------------------------------------------------------
# Orchestration and CLI
# ---------------------------------------------------------------------------

def run_report(output_dir, *, draws: int = 20, stop_time: float | None = None, seed: int = 2014,
               workers: int = 2, progress=None) -> dict:
    """Run everything and write ``report.json``, ``report.md`` and the figures.

    Parameters
    ----------
    output_dir : path
        Folder for the outputs (created).
    draws : int, optional
        Accepted draws of the +-50 % plant experiment (0: skip it).
    stop_time : float, optional
        Simulated time of every run, s (None: the SSD's, 10 s).
    seed : int, optional
        Seed of the plant draws.
    workers : int, optional
        Worker processes.
    progress : callable, optional
        Called with one line per finished run (default: stderr).

    Returns
    -------
    dict
        The content of ``report.json``.
    """
    from cosim.rig.calibrate import snapshot
    from cosim.rig.systems import load_scenarios, ssp_dir

    progress = progress or (lambda line: print(line, file=sys.stderr, flush=True))
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    began = _time.perf_counter()
    plant_draws = draw_plant_perturbations(draws, seed=seed) if draws else []
    with tempfile.TemporaryDirectory(prefix="cosim-report-") as folder:
        # build once here (workers would race) and run private copies of the archives
        snapshot([ssp_dir() / f"{n}.ssp" for n in load_scenarios()], folder)
        jobs = _jobs(stop_time, plant_draws, folder)
        results = _execute(jobs, workers, progress)
    failed = [n for n in load_scenarios() if "metrics" not in results[n]]
    if failed:
        from cosim.errors import CosimError
        raise CosimError(f"scenario runs failed: " + "; ".join(
            f"{n}: {results[n]['message']}" for n in failed))
    scenarios = {n: results[n]["metrics"] for n in load_scenarios()}
    ideal = {n: results[f"{n}_ideal_sensors"]["metrics"] for n in IDEAL_SENSOR_SCENARIOS
             if "metrics" in results.get(f"{n}_ideal_sensors", {})}
    perturbed = (_perturbed_summary([results[f"perturbed_{i:02d}"] for i in range(draws)],
                                    plant_draws) if draws else None)
    walls = [e["wall_time_s"] for e in results.values()]
    report = {"scenarios": scenarios, "ideal_sensors": ideal, "perturbed_plant": perturbed,
              "hip_offsets": {n: _scenario_hip_offset(n) for n in scenarios},
              "stop_time_s": float(stop_time or 10.0),
              "targets": evaluate_targets(scenarios, perturbed, ideal),
              "timing": {"total_s": _time.perf_counter() - began, "runs": len(jobs),
                         "workers": workers, "mean_run_s": float(np.mean(walls)),
                         "per_run_s": {n: e["wall_time_s"] for n, e in results.items()}}}
    report["figures"] = _figures(results, out)
    report["time_series"] = _write_time_series(
        {n: results[n] for n in [*scenarios, *(f"{n}_ideal_sensors" for n in ideal)]}, out)
    report["timing"]["total_s"] = _time.perf_counter() - began
    raise_if_interrupted()  # a signal whose exception was swallowed still stops the report
    _write_together({out / "report.json": json.dumps(report, indent=2) + "\n",
                     out / "report.md": _markdown(report)})
    progress(f"cosim report: wrote {out / 'report.md'} in {report['timing']['total_s']:.0f} s")
    return report


def _write_time_series(results: dict, out: Path) -> list[str]:
    """Each run's recorded signals as ``timeseries/<name>.csv`` (SI, header ``time [s]``, names)."""
    folder = out / "timeseries"
    folder.mkdir(exist_ok=True)
    written = []
    for name, entry in results.items():
        sig = entry.get("signals")
        if not sig:
            continue
        names = [k for k in sig if k != "time"]
        table = np.column_stack([sig["time"], *(sig[k] for k in names)])
        path = folder / f"{name}.csv"
        np.savetxt(path, table, delimiter=",", header=",".join(["time [s]", *names]),
                   comments="", fmt="%.10g")
        written.append(str(path.relative_to(out)))
    return written


def _write_together(texts: dict) -> None:
    """Write each file beside its target, then rename them all into place.

    An interruption while writing leaves the previous report (if any) as it was.
    """
    import os

    for path, text in texts.items():
        path.with_name(path.name + ".part").write_text(text)
    for path in texts:
        os.replace(path.with_name(path.name + ".part"), path)


def register(subparsers) -> None:
    """Add ``cosim report`` to an argparse subparsers object."""
    parser = subparsers.add_parser(
        "report", help="reproduce the paper's Sec. 5 (Table 1, Figs. 4, 6-12)",
        description="Run the six scenarios and the +-50 % perturbed-plant experiment "
                    "(2 worker processes) and write report.json, report.md and the figures.",
        epilog="examples:\n  cosim report --output-dir results/report\n"
               "  cosim report --draws 5 --stop-time 6\n\n"
               "Ctrl-C or SIGTERM stops every run: no report is written, exit 130.",
        formatter_class=HelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=Path("results/report"),
                        help="output folder")
    parser.add_argument("--draws", type=int, default=20, help="perturbed-plant draws (0: none)")
    parser.add_argument("--seed", type=int, default=2014, help="seed of the draws")
    parser.add_argument("--stop-time", type=float, default=None,
                        help="simulated time per run, s (default: the SSD's 10 s)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.set_defaults(handler=_run)


@interruptible("no report written")
def _run(args) -> int:
    if args.draws < 0:
        raise ValueError(f"--draws must be >= 0; got {args.draws}")
    report = run_report(args.output_dir, draws=args.draws, stop_time=args.stop_time,
                        seed=args.seed, workers=args.workers)
    failed = [t["target"] for t in report["targets"] if not t["pass"]]
    print(f"{args.output_dir / 'report.md'}: {len(report['targets']) - len(failed)} of "
          f"{len(report['targets'])} targets met")
    return 0
