"""The paper's claims (MODEL.md, last section), checked against the measured metrics.

``write_report(out)`` reads ``out/metrics.csv`` (and the per-run CSVs for the overshoot) and
writes ``out/claims.md``: each claim with the numbers and a verdict, holds / partly / does
not hold. The verdict rules are stated in the report; the defaults are never tuned to pass.

For an arm of n > 1 sections (runs.json's ``sections``) the same checks are new results, not
the paper's; the report says so, quotes the largest stable communication step of the linear
analysis for n sections, and sets the metrics beside those of the one-section arm
(``out/one_section/``, which ``softarm study --sections n`` runs or ``--baseline`` names).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.runtime.outputs import read_json, write_atomic, write_json
from cosim.studies.figures import LABELS
from cosim.studies.paper import RUNS_FILE, VARIANT_DIR, overshoot, read_metrics
from cosim.studies.seeds import (
    SPREAD_HEADER,
    SUMMARY_FILE,
    read_seed_metrics,
    seeds_text,
    spread,
    spread_rows,
)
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


Checks = dict[str, bool]  # a claim's checks by name: the claim holds when all do


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims (MODEL.md): ``evaluate(m, overshoot)`` takes the metrics of
    the study's controllers (``m[controller][metric]``, floats) and a function giving a
    controller's overshoot (m), and returns the named checks and the evidence lines. The
    one source of the claim checks, for the single-seed report and for every seed."""

    study: int
    text: str
    controllers: tuple[str, ...]
    evaluate: Callable[[dict, Callable[[str], float] | None], tuple[Checks, list[str]]]
    uses_runs: bool = False  # reads the run CSVs (overshoot): not checked over seeds


def _study1(m: dict, shoot: Callable[[str], float] | None) -> tuple[Checks, list[str]]:
    pd, pa, kin = m["pdfl"], m["passivity"], m["kinematic"]
    ratio = max(pd["rms_steady_m"], pa["rms_steady_m"]) / min(pd["rms_steady_m"],
                                                               pa["rms_steady_m"])
    overshoots = {c: shoot(c) for c in ("kinematic", "pdfl", "passivity")}
    checks = {"PD+FL and passivity comparable": ratio < 3.0,
              "kinematic saturates": kin["saturated_fraction"] > 0,
              "kinematic overshoots": overshoots["kinematic"] > 2 * max(overshoots["pdfl"],
                                                                        overshoots["passivity"])}
    return checks, [
        f"steady-state RMS tip error: {_ranking(m)}; PD+FL/passivity ratio {ratio:.2f} "
        "(comparable: < 3)",
        f"kinematic saturated {100 * kin['saturated_fraction']:.1f} % of samples, "
        f"max |tau| {kin['max_abs_tau_N']:.0f} N (PD+FL {pd['max_abs_tau_N']:.0f} N, "
        f"passivity {pa['max_abs_tau_N']:.0f} N)",
        "overshoot (largest excursion of a tip coordinate past the target, 0-2 s): "
        + ", ".join(f"{LABELS[c]} {_mm(v)}" for c, v in overshoots.items())
        + " (overshoots: more than twice the dynamic controllers')"]


def _study2(m: dict, shoot: Callable[[str], float] | None) -> tuple[Checks, list[str]]:
    s = {c: m[c]["rms_steady_m"] for c in m}
    return ({"adaptive < passivity": s["adaptive"] < s["passivity"],
             "passivity < PD+FL": s["passivity"] < s["pdfl"]},
            [f"steady-state RMS tip error: {_ranking(m)}",
             f"transient RMS: {_ranking(m, 'rms_transient_m')}"])


def _study3(m: dict, shoot: Callable[[str], float] | None) -> tuple[Checks, list[str]]:
    s = {c: m[c]["rms_steady_m"] for c in m}
    return ({"PD+FL + hyst. comp. best": s["pdfl_hc"] == min(s.values()),
             "PD+FL worst": s["pdfl"] == max(s.values())},
            [f"steady-state RMS tip error: {_ranking(m)}"])


def _study4(m: dict, shoot: Callable[[str], float] | None) -> tuple[Checks, list[str]]:
    s = {c: m[c]["rms_steady_m"] for c in m}
    chatter = {c: m[c]["chattering_N"] for c in m}
    checks = {"ideal best": s["pdfl_hc"] == min(s.values()),
              "sigma < adaptive": s["adaptive_sigma"] < s["adaptive"],
              "sigma < passivity": s["adaptive_sigma"] < s["passivity"],
              "PD+FL chatters most": max(chatter, key=chatter.get) == "pdfl"}
    return checks, [
        f"steady-state RMS tip error: {_ranking(m)}",
        "chattering index (RMS of force increments): " + ", ".join(
            f"{LABELS[c]} {v:.3f} N" for c, v in sorted(chatter.items(), key=lambda kv: -kv[1])),
        "checks: " + ", ".join(f"{name} {ok}" for name, ok in checks.items()),
        "adaptive + sigma-mod. is saturated "
        f"{100 * m['adaptive_sigma']['saturated_fraction']:.1f} % of the time"]


CLAIMS = (
    Claim(1, "Study 1 (exact model): PD+FL and passivity are comparable; the kinematic "
          "controller overshoots and saturates.", ("kinematic", "pdfl", "passivity"), _study1,
          uses_runs=True),
    Claim(2, "Study 2 (parametric uncertainty): adaptive passivity is best, passivity next, "
          "PD+FL worst.", ("pdfl", "passivity", "adaptive"), _study2),
    Claim(3, "Study 3 (hysteresis): PD+FL with hysteresis compensation is best, PD+FL worst.",
          ("pdfl", "pdfl_hc", "passivity", "adaptive"), _study3),
    Claim(4, "Study 4 (practical): the ideal (PD+FL + hysteresis compensation, exact model) is "
          "best; adaptive with sigma modification beats adaptive without and passivity; "
          "PD+FL chatters most.", ("pdfl_hc", "pdfl", "passivity", "adaptive",
                                   "adaptive_sigma"), _study4),
)


def sections_of(out: Path) -> int:
    """The number of sections the study folder's runs are of (runs.json; 1 if unrecorded)."""
    return int(read_json(Path(out) / RUNS_FILE).get("sections", 1))


def claims(out: Path) -> list[tuple[str, str, str | None, list[str], list[str]]]:
    """(claim, verdict, over seeds, evidence lines, notes) for every study present in
    metrics.csv; "over seeds" (:func:`over_seeds_text`) says on how many of the seeds of
    metrics_seeds.csv the claim holds (None: the study was not run over seeds); the notes
    explain a measured failure (study 4's, :func:`_study4_notes`), empty where none applies."""
    rows = read_metrics(out / "metrics.csv")
    seed_rows = read_seed_metrics(out)
    sections = sections_of(out)
    found = []
    for claim in CLAIMS:
        m = _by(rows, claim.study)
        if not set(claim.controllers) <= set(m):
            continue
        checks, evidence = claim.evaluate(
            m, lambda c, n=claim.study: _overshoot(out, n, c))
        notes: list[str] = []
        if claim.study == 4:
            stability, limit = _sampled_stability(sections=sections)
            evidence += stability + _variant_lines(out, m)
            notes = _study4_notes(checks, limit)
        verdict = _verdict(list(checks.values()))
        if sections > 1 and verdict != "**holds**":
            evidence += _stability_beside(claim, sections)
        over = claim_over_seeds(claim, seed_rows)
        found.append((claim.text, verdict, None if over is None else over_seeds_text(over),
                      evidence, notes))
    return found


def claim_over_seeds(claim: Claim, rows: list[dict]) -> dict | None:
    """The seeds of metrics_seeds.csv's ``rows`` on which ``claim`` holds (every check), by
    the same checks as the single-seed report: ``{"claim", "seeds"`` (those with a row of
    every controller the claim compares), ``"holds_on"`` (seeds), ``"checks"`` (name: how
    many seeds it holds on), ``"incomplete"`` (seeds lacking a controller's row)``}``;
    None when no seed has every controller, or the claim reads the run CSVs."""
    if claim.uses_runs:
        return None
    by_seed: dict[int, list[dict]] = {}
    for r in rows:
        if int(r["study"]) == claim.study:
            by_seed.setdefault(int(r["seed"]), []).append(r)
    complete = sorted(k for k, rs in by_seed.items()
                      if set(claim.controllers) <= {r["controller"] for r in rs})
    if not complete:
        return None
    holds, counts = [], {}
    for k in complete:
        checks, _ = claim.evaluate(_by(by_seed[k], claim.study), None)
        if all(checks.values()):
            holds.append(k)
        for name, ok in checks.items():
            counts[name] = counts.get(name, 0) + bool(ok)
    return {"claim": claim.text, "study": claim.study, "seeds": complete, "holds_on": holds,
            "checks": counts, "incomplete": sorted(set(by_seed) - set(complete))}


def over_seeds_text(over: dict) -> str:
    """A claim's result over seeds: "**holds over seeds**" when it holds on all of them,
    else on how many (and which fraction); then each check's count."""
    n, k = len(over["seeds"]), len(over["holds_on"])
    verdict = ("**holds over seeds** (on every one)" if k == n
               else f"**holds on {k} of {n} seeds** ({100 * k / n:.0f} %)")
    text = (f"over {seeds_text(over['seeds'])}: {verdict}; each check: "
            + ", ".join(f"{name} {c}/{n}" for name, c in over["checks"].items()))
    if over["incomplete"]:
        text += (f"; not counted: {seeds_text(over['incomplete'])}, without every "
                 "controller's run")
    return text


def seed_summary(out: Path) -> dict:
    """Per study of metrics_seeds.csv (``"study4"``): :func:`cosim.studies.seeds.spread`
    with ``"claims"``, each claim's :func:`claim_over_seeds`."""
    rows = read_seed_metrics(out)
    summary = {}
    for number in sorted({int(r["study"]) for r in rows}):
        entry = spread(rows, number)
        entry["claims"] = [over for claim in CLAIMS if claim.study == number
                           and (over := claim_over_seeds(claim, rows)) is not None]
        summary[f"study{number}"] = entry
    return summary


def write_seed_summary(out: Path) -> dict:
    """Write :func:`seed_summary` to ``out/metrics_seeds_summary.json`` (removed when there
    is no run over seeds) and return it."""
    summary = seed_summary(Path(out))
    path = Path(out) / SUMMARY_FILE
    if summary:
        write_json(path, summary)
    else:
        path.unlink(missing_ok=True)
    return summary


def over_seeds_lines(entry: dict) -> list[str]:
    """One line per claim of a study's :func:`seed_summary` entry (``softarm study``'s
    stdout)."""
    return [f"claim of study {over['study']}: {over_seeds_text(over).replace('**', '')}"
            for over in entry["claims"]]


def _sampled_stability(controller: str = "adaptive_sigma", study: int = 4,
                       sections: int = 1) -> tuple[list[str], float | None]:
    """The linear analysis' largest stable communication step of a study's loop: (the
    report's line, the step in s, or None where the analysis found no operating point)."""
    arm = "" if sections == 1 else f" --sections {sections}"
    try:
        from cosim.analysis.stability import analyse

        limit = analyse(study, controller, sections=sections).max_stable_step()
    except Exception as exc:  # the report still stands without this line
        return [f"(sampled-data analysis of {controller}{arm} unavailable: {exc})"], None
    head = (f"linear sampled-data analysis (`softarm stability --study {study} --controller "
            f"{controller}{arm}`): ")
    if limit == 0.0:
        return [head + "the continuous loop is unstable at its operating point"], limit
    if math.isinf(limit):
        return [head + "stable at every communication step up to 200 ms"], limit
    beyond = ("beyond it: what chatters is a limit cycle bounded by the saturation"
              if controller == "adaptive_sigma" else "beyond it")
    return [head + f"largest stable communication step {1e3 * limit:.2f} ms under "
            "feedthrough ordering; the 1 ms run is "
            + (beyond if limit < 1e-3 else "within it")], limit


def _stability_beside(claim: Claim, sections: int) -> list[str]:
    """For an arm of several sections, where a claim does not hold: each of its controllers'
    largest stable communication step (issue #20.3: a setting of the paper that does not
    carry over is reported with the analysis beside it, not tuned)."""
    return [line for c in claim.controllers if not (claim.study == 4 and c == "adaptive_sigma")
            for line in _sampled_stability(c, claim.study, sections)[0]]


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


NOTES_HEADER = "## Notes on what does not hold"

#: Why study 4's "PD+FL chatters most" fails where it does (written when that check fails).
NOTE_CHATTER = """\
- *PD+FL chatters most* (study 4) does not hold here. Every controller is fed the same
  high-gain-observer estimates `q_hat`, `qd_hat`; PD+FL's gain from estimation noise to force
  (`M Kd + D_hat` on `qd_hat`) is below that of the adaptive laws, whose estimates are driven
  by `gamma Y^T r` with `gamma` = 1e3-1e6. Feeding the controllers the raw sensor `q` instead
  of `q_hat` was tried and does not change the ranking. We found no variant within the paper's
  setup that makes it hold, and did not tune one."""

#: Why the sigma-modified law chatters (written when the analysis puts 1 ms beyond its limit).
NOTE_SIGMA = """\
- The paper's sigma modification (leak toward 0, `sigma` = 1e3 1/s with `gamma` = 1e6) pulls
  `theta_hat` toward `-(gamma/sigma) Y^T r`, a high-gain term. Sampled at 1 kHz with
  zero-order hold this loop is beyond its largest stable step (study 4's analysis line), so
  its force chatters in a limit cycle that the saturation bounds; at a communication step
  below that limit (e.g. `softarm study 4 --step 2.5e-4 --controllers adaptive_sigma`) the
  limit cycle is gone. The variant that leaks toward the initial estimates
  (`softarm study 4 --sigma-toward-initial`, run by `softarm study all` into
  `variant_sigma_toward_initial/`) keeps `theta_hat` near the model's values; its numbers are
  in the study-4 section above."""


def _study4_notes(checks: dict[str, bool], limit: float | None) -> list[str]:
    """The notes that explain study 4's measured failures: each only where it applies."""
    return ([NOTE_CHATTER] if not checks["PD+FL chatters most"] else []) + \
        ([NOTE_SIGMA] if limit is not None and 0.0 < limit < 1e-3 else [])


def seed_statement(out: Path) -> list[str]:
    """The report's line on the noise seed, from runs.json: the seed each study with noise
    ran at (said when its controllers' seeds differ), the studies without noise (the seed
    has no effect on them), and the studies also run over seeds."""
    runs = read_json(Path(out) / RUNS_FILE).get("runs", {})
    rows = read_metrics(Path(out) / "metrics.csv")
    seeded, noiseless, unknown = {}, [], []
    for number in sorted({int(r["study"]) for r in rows}):
        entries = [runs.get(f"study{number}_{r['controller']}", {}) for r in rows
                   if int(r["study"]) == number]
        if any("seed" not in e for e in entries):
            unknown.append(number)
        elif all(e["seed"] is None for e in entries):
            noiseless.append(number)
        else:
            seeded[number] = {r["controller"]: runs[f"study{number}_{r['controller']}"]["seed"]
                              for r in rows if int(r["study"]) == number}
    parts = []
    for number, by_controller in seeded.items():
        values = sorted({v for v in by_controller.values() if v is not None})
        if len(values) == 1:
            parts.append(f"study {number} ran with the sensor's noise seed {values[0]} "
                         "(`--seed`)")
        else:
            parts.append(f"study {number}'s controllers ran at different noise seeds ("
                         + ", ".join(f"{c}: {v}" for c, v in by_controller.items())
                         + "), so its comparison mixes noise realisations")
    if noiseless:
        names, many = ", ".join(map(str, noiseless)), len(noiseless) > 1
        parts.append(f"{'studies' if many else 'study'} {names} {'have' if many else 'has'} "
                     "no measurement noise, so the seed has no effect on "
                     f"{'them' if many else 'it'} (run once whatever `--seeds`)")
    if unknown:
        parts.append("the seed of study " + ", ".join(map(str, unknown))
                     + " is not recorded (runs.json from before issue #22)")
    summary = seed_summary(out)
    for key, entry in summary.items():
        parts.append(f"study {key[5:]} also ran over {seeds_text(entry['seeds'])} "
                     f"(`--seeds`): each of its claims says on how many of them it holds, and "
                     f"\"Spread over noise seeds: study {key[5:]}\" below gives the spread of "
                     "its metrics")
    return [("Noise seed: " + "; ".join(parts) + ".")] if parts else []


#: where ``softarm study --sections n`` puts the one-section arm's runs it compares with
BASELINE_DIR = "one_section"
#: the metrics set side by side for n sections and one
COMPARED = (("rms_steady_m", "steady RMS (mm)", 1e3, 3), ("rms_transient_m",
            "transient RMS (mm)", 1e3, 2), ("saturated_fraction", "saturated (%)", 100.0, 1),
            ("chattering_N", "chattering (N)", 1.0, 3))


def comparison_lines(out: Path, baseline: Path, sections: int) -> list[str]:
    """The side-by-side table of the n-section runs (``out``) and the one-section runs
    (``baseline``): per study and controller, each metric of :data:`COMPARED`."""
    mine = read_metrics(Path(out) / "metrics.csv")
    theirs = {(int(r["study"]), r["controller"]): r
              for r in read_metrics(Path(baseline) / "metrics.csv")}
    header = ["study", "controller"] + [f"{label}: 1 / {sections} sections"
                                        for _, label, _, _ in COMPARED]
    lines = [f"## One section and {sections} sections side by side", "",
             f"The same studies, settings and seed on the paper's one-section arm (`{baseline}`)"
             f" and on {sections} sections (the task scaled to the arm's length, MODEL.md). "
             "Metrics of the true tip, in each arm's own task.", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in mine:
        one = theirs.get((int(r["study"]), r["controller"]))
        cells = [r["study"], LABELS.get(r["controller"], r["controller"])]
        for key, _, scale, decimals in COMPARED:
            mine_value = float(r[key]) * scale
            one_value = "-" if one is None else f"{float(one[key]) * scale:.{decimals}f}"
            cells.append(f"{one_value} / {mine_value:.{decimals}f}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def write_report(out: Path) -> Path:
    out = Path(out)
    sections = sections_of(out)
    arm = ("" if sections == 1 else
           f" on an arm of {sections} sections (new results, not the paper's)")
    lines = [f"# The paper's claims, checked{arm}", "",
             *([] if sections == 1 else [
                 f"The paper studies one section; these are the same checks on {sections} "
                 "chained sections (MODEL.md, \"Arms of several sections\": every section the "
                 "paper's, the task scaled by the arm's length, the studies' settings per "
                 "actuator). Nothing was tuned for them: where a verdict differs from the "
                 "one-section arm's, it is what was measured.", ""]),
             "Measured by `softarm study` with the defaults of MODEL.md (1 ms communication "
             "step, feedthrough ordering, 10 s runs; steady state = 2-10 s; plant and "
             f"observer integrated by ROS34PW2 under error control at rtol {DEFAULT_RTOL:g}, "
             f"atol {DEFAULT_ATOL:g}, converged: tightening both tenfold moves no steady RMS "
             "by more than 0.5 %). A claim *holds* when every check listed holds, *partly* "
             "when some do.", "", *seed_statement(out), ""]
    found = claims(out)
    for claim, verdict, over, evidence, _ in found:
        lines += [f"## {claim}", "", f"Verdict: {verdict}" + (
            f" (the single-seed runs)\n\n{over[0].upper()}{over[1:]}" if over else ""), ""]
        lines += [f"- {e}" for e in evidence] + [""]
    notes = [note for *_, claim_notes in found for note in claim_notes]
    if notes:
        lines += [NOTES_HEADER, "", *"\n".join(notes).splitlines(), ""]
    for key, entry in seed_summary(out).items():
        lines += [f"## Spread over noise seeds: study {key[5:]}", "",
                  f"Each controller of study {key[5:]} run at {seeds_text(entry['seeds'])} "
                  "(`--seeds`; every row in `metrics_seeds.csv`, these numbers in "
                  "`metrics_seeds_summary.json`): mean, sample standard deviation (n - 1), "
                  "min and max over the seeds of every metric the noise drives.", "",
                  "| " + " | ".join(SPREAD_HEADER) + " |", "|" + "---|" * len(SPREAD_HEADER)]
        lines += ["| " + " | ".join(r) + " |" for r in spread_rows(entry)] + [""]
    baseline = out / BASELINE_DIR
    if sections > 1 and (baseline / "metrics.csv").is_file():
        lines += comparison_lines(out, baseline, sections)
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
