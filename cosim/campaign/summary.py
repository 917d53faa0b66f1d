"""summary.csv and sobol.csv of a campaign.

summary.csv, one row per controller:
    sections (the arm's: the campaign's ``sections``), n, n_failed (runs not ok: failed or
    diverged), n_diverged;
    per metric M: M_mean, M_q05, M_q50, M_q95 over the ok runs;
    per other controller O: p_beats_O, p_beats_O_low, p_beats_O_high: the fraction of draws in
    which this controller's rms_steady_m is lower than O's, with a 95 % Wilson score interval.
    Draws are paired (common random numbers): in each draw a run that is not ok, or has no
    finite rms_steady_m, loses to one that has; draws where neither has are left out.
    The interval treats the draws as independent, which they are for "monte-carlo"; for the
    stratified designs (latin-hypercube, sobol) it is conservative.

sobol.csv (design "sobol"): per controller and parameter S1, S1_conf, ST, ST_conf of
rms_steady_m from ``SALib.analyze.sobol`` (first and total order, 95 % bootstrap confidence,
resampling seeded with the spec's seed). A controller with a run that is not ok gets NaN
indices: Saltelli's estimator needs every point.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from . import design
from .runner import OK
from .spec import CampaignSpec

Z95 = 1.959963984540054
QUANTILES = {"q05": 0.05, "q50": 0.50, "q95": 0.95}
RANKED = "rms_steady_m"


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float, float]:
    """(k/n, lower, upper): the Wilson score interval of a binomial proportion."""
    if n == 0:
        return math.nan, math.nan, math.nan
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return p, max(0.0, centre - half), min(1.0, centre + half)


def scores(runs: pd.DataFrame, controller: str, metric: str = RANKED) -> pd.Series:
    """``metric`` per draw for ``controller``; +inf where the run is not ok or not finite."""
    rows = runs[runs["controller"] == controller].set_index("draw")
    values = rows[metric].where((rows["status"] == OK) & np.isfinite(rows[metric]), np.inf)
    return values.astype(float)


def beats(runs: pd.DataFrame, a: str, b: str, metric: str = RANKED
          ) -> tuple[int, int]:
    """(draws in which ``a`` has the lower ``metric``, draws compared)."""
    sa, sb = scores(runs, a, metric), scores(runs, b, metric)
    sa, sb = sa.align(sb, join="inner")
    compared = ~(np.isinf(sa) & np.isinf(sb))
    return int((sa[compared] < sb[compared]).sum()), int(compared.sum())


def all_best(runs: pd.DataFrame, order: list[str], metric: str = RANKED) -> tuple[int, int]:
    """(draws in which ``order`` is the ranking by ``metric``, best first; draws with every
    controller's score)."""
    table = pd.concat({c: scores(runs, c, metric) for c in order}, axis=1, join="inner")
    table = table[np.isfinite(table).all(axis=1)]
    ranked = (table.diff(axis=1).iloc[:, 1:] > 0).all(axis=1)
    return int(ranked.sum()), len(table)


def summary(runs: pd.DataFrame, controllers: list[str], metrics: list[str],
            sections: int = 1) -> pd.DataFrame:
    """The summary.csv table (module docstring) of a campaign on an arm of ``sections``."""
    out = []
    for c in controllers:
        mine = runs[runs["controller"] == c]
        ok = mine[mine["status"] == OK]
        row = {"controller": c, "sections": int(sections), "n": len(mine),
               "n_failed": int((mine["status"] != OK).sum()),
               "n_diverged": int((mine["status"] == "diverged").sum())}
        for m in metrics:
            values = ok[m].to_numpy(dtype=float)
            values = values[np.isfinite(values)]
            row[f"{m}_mean"] = float(values.mean()) if values.size else math.nan
            for name, q in QUANTILES.items():
                row[f"{m}_{name}"] = float(np.quantile(values, q)) if values.size else math.nan
        for other in controllers:
            if other != c:
                p, low, high = wilson(*beats(runs, c, other))
                row |= {f"p_beats_{other}": p, f"p_beats_{other}_low": low,
                        f"p_beats_{other}_high": high}
        out.append(row)
    return pd.DataFrame(out)


def sobol(runs: pd.DataFrame, spec: CampaignSpec, metric: str = RANKED) -> pd.DataFrame:
    """The sobol.csv table: controller, parameter, S1, S1_conf, ST, ST_conf."""
    from SALib.analyze import sobol as salib_sobol

    problem = design.problem(spec)
    expected = len(design.unit_points(spec))
    out = []
    for c in spec.controllers:
        mine = runs[runs["controller"] == c].sort_values("draw")
        y = mine[metric].to_numpy(dtype=float)
        complete = (len(mine) == expected and (mine["status"] == OK).all()
                    and np.isfinite(y).all())
        if complete:
            s = salib_sobol.analyze(problem, y, calc_second_order=False, seed=spec.seed,
                                    print_to_console=False)
        for j, name in enumerate(problem["names"]):
            row = {"controller": c, "parameter": name}
            for key in ("S1", "S1_conf", "ST", "ST_conf"):
                row[key] = float(s[key][j]) if complete else math.nan
            out.append(row)
    return pd.DataFrame(out, columns=["controller", "parameter", "S1", "S1_conf", "ST",
                                      "ST_conf"])
