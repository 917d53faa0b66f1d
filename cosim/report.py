"""The paper's claims (MODEL.md, last section), checked against the measured metrics.

``write_report(out)`` reads ``out/metrics.csv`` (and the per-run CSVs for the overshoot) and
writes ``out/claims.md``: each claim with the numbers and a verdict, holds / partly / does
not hold. The verdict rules are stated in the report; the defaults are never tuned to pass.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .figures import LABELS
from .studies import overshoot, read_metrics


def _by(rows, study):
    return {r["controller"]: {k: (float(v) if k not in ("controller",) else v)
                              for k, v in r.items()} for r in rows if int(r["study"]) == study}


def _mm(x):
    return f"{1e3 * x:.3f} mm"


def _overshoot(out: Path, study: int, controller: str) -> float:
    path = out / f"study{study}_{controller}.csv"
    if not path.is_file():
        return float("nan")
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        data = np.array([[float(x) for x in row] for row in reader])
    def cols(name):
        return data[:, [header.index(f"{name}[{i}]") for i in (1, 2, 3)]]

    return overshoot(data[:, header.index("time")], cols("plant.tip"), cols("trajectory.tip_d"))


def _verdict(checks: list[bool]) -> str:
    if all(checks):
        return "**holds**"
    if any(checks):
        return "**partly holds**"
    return "**does not hold**"


def _ranking(m: dict, key: str = "rms_steady_m") -> str:
    order = sorted(m, key=lambda c: m[c][key])
    return " < ".join(f"{LABELS.get(c, c)} ({_mm(m[c][key])})" for c in order)


def claims(out: Path) -> list[tuple[str, str, list[str]]]:
    """(claim, verdict, evidence lines) for every study present in metrics.csv."""
    rows = read_metrics(out / "metrics.csv")
    found = []
    m = _by(rows, 1)
    if {"kinematic", "pdfl", "passivity"} <= set(m):
        pd, pa, kin = m["pdfl"], m["passivity"], m["kinematic"]
        ratio = max(pd["rms_steady_m"], pa["rms_steady_m"]) / min(pd["rms_steady_m"],
                                                                   pa["rms_steady_m"])
        shoot = {c: _overshoot(out, 1, c) for c in ("kinematic", "pdfl", "passivity")}
        checks = [ratio < 3.0, kin["saturated_fraction"] > 0,
                  shoot["kinematic"] > 2 * max(shoot["pdfl"], shoot["passivity"])]
        found.append((
            "Study 1 (exact model): PD+FL and passivity are comparable; the kinematic "
            "controller overshoots and saturates.", _verdict(checks),
            [f"steady-state RMS tip error: {_ranking(m)}; PD+FL/passivity ratio {ratio:.2f} "
             "(comparable: < 3)",
             f"kinematic saturated {100 * kin['saturated_fraction']:.1f} % of samples, "
             f"max |tau| {kin['max_abs_tau_N']:.0f} N (PD+FL {pd['max_abs_tau_N']:.0f} N, "
             f"passivity {pa['max_abs_tau_N']:.0f} N)",
             "overshoot (largest excursion of a tip coordinate past the target, 0-2 s): "
             + ", ".join(f"{LABELS[c]} {_mm(v)}" for c, v in shoot.items())
             + " (overshoots: more than twice the dynamic controllers')"]))
    m = _by(rows, 2)
    if {"pdfl", "passivity", "adaptive"} <= set(m):
        s = {c: m[c]["rms_steady_m"] for c in m}
        checks = [s["adaptive"] < s["passivity"], s["passivity"] < s["pdfl"]]
        found.append((
            "Study 2 (parametric uncertainty): adaptive passivity is best, passivity next, "
            "PD+FL worst.", _verdict(checks),
            [f"steady-state RMS tip error: {_ranking(m)}",
             f"transient RMS: {_ranking(m, 'rms_transient_m')}"]))
    m = _by(rows, 3)
    if {"pdfl", "pdfl_hc", "passivity", "adaptive"} <= set(m):
        s = {c: m[c]["rms_steady_m"] for c in m}
        checks = [s["pdfl_hc"] == min(s.values()), s["pdfl"] == max(s.values())]
        found.append((
            "Study 3 (hysteresis): PD+FL with hysteresis compensation is best, PD+FL worst.",
            _verdict(checks), [f"steady-state RMS tip error: {_ranking(m)}"]))
    m = _by(rows, 4)
    if {"pdfl_hc", "pdfl", "passivity", "adaptive", "adaptive_sigma"} <= set(m):
        s = {c: m[c]["rms_steady_m"] for c in m}
        chatter = {c: m[c]["chattering_N"] for c in m}
        checks = [s["pdfl_hc"] == min(s.values()),
                  s["adaptive_sigma"] < s["adaptive"], s["adaptive_sigma"] < s["passivity"],
                  max(chatter, key=chatter.get) == "pdfl"]
        found.append((
            "Study 4 (practical): the ideal (PD+FL + hysteresis compensation, exact model) is "
            "best; adaptive with sigma modification beats adaptive without and passivity; "
            "PD+FL chatters most.", _verdict(checks),
            [f"steady-state RMS tip error: {_ranking(m)}",
             "chattering index (RMS of force increments): " + ", ".join(
                 f"{LABELS[c]} {v:.3f} N" for c, v in sorted(chatter.items(),
                                                              key=lambda kv: -kv[1])),
             f"checks: ideal best {checks[0]}, sigma < adaptive {checks[1]}, "
             f"sigma < passivity {checks[2]}, PD+FL chatters most {checks[3]}"]))
    return found


def write_report(out: Path) -> Path:
    out = Path(out)
    lines = ["# The paper's claims, checked", "",
             "Measured by `softarm study` with the defaults of MODEL.md (1 ms communication "
             "step, feedthrough ordering, 10 s runs; steady state = 2-10 s). A claim *holds* "
             "when every check listed holds, *partly* when some do.", ""]
    for claim, verdict, evidence in claims(out):
        lines += [f"## {claim}", "", f"Verdict: {verdict}", ""]
        lines += [f"- {e}" for e in evidence] + [""]
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    lines += ["## Metrics", "", "| " + " | ".join(rows[0].keys()) + " |",
              "|" + "---|" * len(rows[0])]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(v) for v in r.values()) + " |")
    path = out / "claims.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _fmt(value: str) -> str:
    try:
        x = float(value)
    except ValueError:
        return value
    return value if x.is_integer() and abs(x) < 100 else f"{x:.4g}"
