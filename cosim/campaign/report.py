"""report.md: the paper's study-2 and study-4 claims re-checked over a campaign.

Each claim is split into paired comparisons over the draws ("adaptive beats passivity on
rms_steady_m in X % of plants [95 % Wilson CI]", see ``summary``). A comparison *holds over the
campaign* when its interval lies above 50 %, *fails* when it lies below, and is *undecided*
otherwise; a claim holds when all of its comparisons hold, partly when some do. A claim is
checked only on a campaign of its own study's loop that includes its controllers.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from cosim.studies.figures import LABELS

from .runner import OK
from .spec import CampaignSpec
from .summary import RANKED, all_best, beats, scores, wilson

#: (study, claim, [(winner, loser)] on rms_steady_m, [full ranking best first])
CLAIMS = [
    (2, "Study 2 (parametric uncertainty): adaptive passivity is best, passivity next, PD+FL "
        "worst.", [("adaptive", "passivity"), ("passivity", "pdfl"), ("adaptive", "pdfl")],
     ["adaptive", "passivity", "pdfl"]),
    (4, "Study 4 (practical): the ideal (PD+FL + hysteresis compensation, exact model) is "
        "best; adaptive with sigma modification beats adaptive without and passivity; PD+FL "
        "chatters most.",
     [("pdfl_hc", "pdfl"), ("pdfl_hc", "passivity"), ("pdfl_hc", "adaptive"),
      ("pdfl_hc", "adaptive_sigma"), ("adaptive_sigma", "adaptive"),
      ("adaptive_sigma", "passivity")], []),
]
CHATTER_CLAIM = (4, "pdfl")  # in study 4, PD+FL has the largest chattering_N in each draw
#: the summary.csv columns that report.md shows (with the p_beats_<other> estimates)
BRIEF = ("controller", "n", "n_failed", "n_diverged", "rms_steady_m_q05", "rms_steady_m_q50",
         "rms_steady_m_q95", "rms_transient_m_q50", "max_abs_tau_N_q50",
         "saturated_fraction_q50", "chattering_N_q50")


def _label(c: str) -> str:
    return LABELS.get(c, c)


def _pct(p: float, low: float, high: float) -> str:
    if math.isnan(p):
        return "n/a (no comparable draws)"
    return f"{100 * p:.1f} % [{100 * low:.1f}, {100 * high:.1f}]"


def _judge(low: float, high: float) -> str:
    if math.isnan(low):
        return "undecided"
    return "holds" if low > 0.5 else "fails" if high < 0.5 else "undecided"


def _chatters_most(runs: pd.DataFrame, controller: str, controllers: list[str]
                   ) -> tuple[int, int]:
    table = pd.concat({c: scores(runs, c, "chattering_N") for c in controllers}, axis=1,
                      join="inner")
    table = table[np.isfinite(table).all(axis=1)]
    return int((table.idxmax(axis=1) == controller).sum()), len(table)


def claim_sections(runs: pd.DataFrame, spec: CampaignSpec) -> list[str]:
    lines = []
    for study, text, pairs, ranking in CLAIMS:
        lines += [f"## {text}", ""]
        needed = sorted({c for pair in pairs for c in pair} | set(ranking))
        if spec.study != study:
            lines += [f"Not checked: this campaign runs study {spec.study}'s loop; the claim is "
                      f"about study {study}'s (run a campaign with `study = {study}`).", ""]
            continue
        present = [c for c in needed if c in spec.controllers]
        usable = [(a, b) for a, b in pairs if a in present and b in present]
        verdicts = []
        for a, b in usable:
            p, low, high = wilson(*beats(runs, a, b))
            verdicts.append(_judge(low, high))
            lines.append(f"- {_label(a)} beats {_label(b)} on {RANKED} in "
                         f"{_pct(p, low, high)} of plants: {verdicts[-1]}")
        if ranking and all(c in present for c in ranking):
            p, low, high = wilson(*all_best(runs, ranking))
            lines.append(f"- the full ranking {' < '.join(_label(c) for c in ranking)} holds "
                         f"in {_pct(p, low, high)} of plants")
        if study == CHATTER_CLAIM[0] and CHATTER_CLAIM[1] in spec.controllers:
            p, low, high = wilson(*_chatters_most(runs, CHATTER_CLAIM[1],
                                                  list(spec.controllers)))
            verdicts.append(_judge(low, high))
            lines.append(f"- PD+FL has the largest chattering_N in {_pct(p, low, high)} of "
                         f"plants: {verdicts[-1]}")
        missing = [c for c in needed if c not in spec.controllers]
        if missing:
            lines.append(f"- not checked (controllers not in the campaign): "
                         f"{', '.join(missing)}")
        if verdicts:
            overall = ("holds" if all(v == "holds" for v in verdicts)
                       else "partly holds" if "holds" in verdicts
                       else "does not hold" if all(v == "fails" for v in verdicts)
                       else "undecided")
            lines += ["", f"Verdict over the campaign: **{overall}**"]
        lines.append("")
    return lines


def markdown_table(table: pd.DataFrame) -> list[str]:
    def fmt(v):
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(table.columns) + " |", "|" + "---|" * len(table.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |"
              for row in table.itertuples(index=False)]
    return lines


def write_report(out: Path, spec: CampaignSpec, runs: pd.DataFrame, summary: pd.DataFrame,
                 sobol: pd.DataFrame | None, wall_s: float | None = None) -> Path:
    """Write DIR/report.md; returns its path."""
    statuses = runs["status"].value_counts().to_dict()
    horizon = "10 s (the study's)" if spec.stop is None else f"{spec.stop:g} s"
    arm = ("the paper's one-section arm" if spec.sections == 1 else
           f"an arm of {spec.sections} sections (sections = {spec.sections}: the FMU family "
           f"`<Name>_{spec.sections}s`, the task scaled to the arm)")
    lines = [
        "# Robustness campaign: the paper's claims over uncertain plants", "",
        f"Spec `{spec.source}`: study {spec.study}'s loop on {arm}, controllers "
        f"{', '.join(spec.controllers)}; design `{spec.design}` with samples = {spec.samples}, "
        f"seed {spec.seed}: {runs['draw'].nunique()} plant draws, every controller on every "
        f"draw (common random numbers); horizon {horizon}, step {spec.step:g} s; "
        f"{len(runs)} runs: " + ", ".join(f"{n} {s}" for s, n in sorted(statuses.items()))
        + (f"; {wall_s:.0f} s wall for the runs done in this invocation" if wall_s else "")
        + ".", "",
        "Drawn parameters: " + "; ".join(
            f"`{p.name}` {p.describe()}" for p in spec.factors) + ".", "",
        "A comparison *holds over the campaign* when its 95 % Wilson interval lies above 50 %, "
        "*fails* when below, *undecided* otherwise. A run that is not ok loses to one that is.",
        ""]
    if spec.sections > 1:
        lines += [f"For {spec.sections} sections the claims below are new results, not the "
                  "paper's (it simulates one section): they are checked as for one.", ""]
    if spec.stop is not None and spec.stop < 10.0:
        lines += [f"Note: runs stop at {spec.stop:g} s, not the paper's 10 s; the steady "
                  "window is 2-10 s (`cosim.studies.paper`), so rms_steady_m covers less of it "
                  "(or none below 2 s).", ""]
    lines += claim_sections(runs, spec)
    lines += ["## Summary (the main columns of summary.csv)", ""]
    lines += markdown_table(summary[[c for c in summary.columns if c in BRIEF
                                     or (c.startswith("p_beats_") and not c.endswith(
                                         ("_low", "_high")))]]) + [""]
    if sobol is not None:
        lines += [f"## Sobol indices of {RANKED} (sobol.csv)", ""] + markdown_table(sobol)
        lines.append("")
    failed = runs[runs["status"] != OK]
    if len(failed):
        lines += ["## Runs not ok (first 10)", ""]
        lines += [f"- `{r.run_id}` {r.status}: {str(r.error).splitlines()[0][:300]}"
                  for r in failed.head(10).itertuples()]
        lines.append("")
    path = Path(out) / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
