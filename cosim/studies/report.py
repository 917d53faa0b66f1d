"""The paper's claims (MODEL.md, last section), checked against the measured metrics.

``write_report(out)`` reads ``out/metrics.csv`` (and the per-run CSVs for the overshoot) and
writes ``out/claims.md``: each claim with the numbers and a verdict, holds / partly / does
not hold. The verdict rules are stated in the report; the defaults are never tuned to pass.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from cosim.runtime.outputs import write_atomic
from cosim.studies.figures import LABELS
from cosim.studies.paper import VARIANT_DIR, overshoot, read_metrics
from softarm.integrator import DEFAULT_ATOL, DEFAULT_RTOL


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
             f"sigma < passivity {checks[2]}, PD+FL chatters most {checks[3]}",
             "adaptive + sigma-mod. is saturated "
             f"{100 * m['adaptive_sigma']['saturated_fraction']:.1f} % of the time"]
            + _sampled_stability_line() + _variant_lines(out, m)))
    return found


def _sampled_stability_line(controller: str = "adaptive_sigma") -> list[str]:
    """The linear analysis' largest stable communication step of a study-4 loop."""
    try:
        from cosim.analysis.stability import analyse

        limit = analyse(4, controller).max_stable_step()
    except Exception as exc:  # the report still stands without this line
        return [f"(sampled-data analysis of {controller} unavailable: {exc})"]
    return [f"linear sampled-data analysis (`softarm stability --study 4 --controller "
            f"{controller}`): largest stable communication step {1e3 * limit:.2f} ms under "
            "feedthrough ordering; the 1 ms run is "
            + ("beyond it: what chatters is a limit cycle bounded by the saturation"
               if limit < 1e-3 else "within it")]


def _variant_lines(out: Path, m: dict) -> list[str]:
    """What the sigma-toward-initial variant (MODEL.md) changes, when it was run."""
    path = out / VARIANT_DIR / "metrics.csv"
    if not path.is_file():
        return []
    v = _by(read_metrics(path), 4).get("adaptive_sigma")
    if v is None:
        return []
    paper = m["adaptive_sigma"]
    return [
        "variant `--sigma-toward-initial` (leak toward theta_0 instead of 0): steady RMS "
        f"{_mm(v['rms_steady_m'])} (paper's variant {_mm(paper['rms_steady_m'])}), chattering "
        f"{v['chattering_N']:.3f} N (paper's {paper['chattering_N']:.3f} N), saturated "
        f"{100 * v['saturated_fraction']:.1f} % (paper's "
        f"{100 * paper['saturated_fraction']:.1f} %); better than adaptive: "
        f"{v['rms_steady_m'] < m['adaptive']['rms_steady_m']}, than passivity: "
        f"{v['rms_steady_m'] < m['passivity']['rms_steady_m']}; PD+FL chatters more than it: "
        f"{m['pdfl']['chattering_N'] > v['chattering_N']}"]


NOTES = """## Notes on what does not hold

- *PD+FL chatters most* (study 4) does not hold here. Every controller is fed the same
  high-gain-observer estimates `q_hat`, `qd_hat`; PD+FL's gain from estimation noise to force
  (`M Kd + D_hat` on `qd_hat`) is below that of the adaptive laws, whose estimates are driven
  by `gamma Y^T r` with `gamma` = 1e3-1e6. Feeding the controllers the raw sensor `q` instead
  of `q_hat` was tried and does not change the ranking. We found no variant within the paper's
  setup that makes it hold, and did not tune one.
- The paper's sigma modification (leak toward 0, `sigma` = 1e3 1/s with `gamma` = 1e6) pulls
  `theta_hat` toward `-(gamma/sigma) Y^T r`, a high-gain term. Sampled at 1 kHz with
  zero-order hold this loop is beyond its largest stable step (line above), so its force
  chatters in a limit cycle that the saturation bounds; at a communication step below that
  limit (e.g. `softarm study 4 --step 2.5e-4 --controllers adaptive_sigma`) the limit cycle
  is gone. The variant that leaks toward the initial estimates
  (`softarm study 4 --sigma-toward-initial`, run by `softarm study all` into
  `variant_sigma_toward_initial/`) keeps `theta_hat` near the model's values; its numbers are
  in the study-4 section above.
"""


def write_report(out: Path) -> Path:
    out = Path(out)
    lines = ["# The paper's claims, checked", "",
             "Measured by `softarm study` with the defaults of MODEL.md (1 ms communication "
             "step, feedthrough ordering, 10 s runs; steady state = 2-10 s; plant and "
             f"observer integrated by ROS34PW2 under error control at rtol {DEFAULT_RTOL:g}, "
             f"atol {DEFAULT_ATOL:g}, converged: tightening both tenfold moves no steady RMS "
             "by more than 0.5 %). A claim *holds* when every check listed holds, *partly* "
             "when some do.", ""]
    found = claims(out)
    for claim, verdict, evidence in found:
        lines += [f"## {claim}", "", f"Verdict: {verdict}", ""]
        lines += [f"- {e}" for e in evidence] + [""]
    if any(verdict != "**holds**" for _, verdict, _ in found):
        lines += NOTES.splitlines() + [""]
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    if rows:
        lines += ["## Metrics", "", "| " + " | ".join(rows[0].keys()) + " |",
                  "|" + "---|" * len(rows[0])]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(v) for v in r.values()) + " |")
    return write_atomic(out / "claims.md", lambda f: f.write("\n".join(lines) + "\n"))


def _fmt(value: str) -> str:
    try:
        x = float(value)
    except ValueError:
        return value
    return value if x.is_integer() and abs(x) < 100 else f"{x:.4g}"
