"""The campaign's draws: a function of (spec, seed) only, shared by every controller.

Every design first draws points ``u`` in the unit cube, one dimension per factor (the spec's
drawn parameters, in spec order), then maps each coordinate through the factor's inverse CDF:

    uniform      low + u (high - low)
    normal       mean + std Phi^-1(u)
    truncnormal  scipy.stats.truncnorm's ppf: mean + std Phi^-1(Phi(a) + u (Phi(b) - Phi(a))),
                 a = (low - mean)/std, b = (high - mean)/std (computed in the tails without
                 cancellation)
    lognormal    exp(mu + sigma Phi^-1(u))    (scipy.stats.lognorm(s=sigma, scale=exp(mu)))
    integers     low + floor(u (high - low))  (high excluded, as numpy's integers)

Phi^-1 is taken of u clipped to [1e-12, 1 - 1e-12] (a design may put a point on the cube's
face), so normal and lognormal draws stay within 7.03 std of the mean (of ln X).

Designs:
    monte-carlo       ``samples`` iid points of numpy's PCG64 seeded with ``seed``
    latin-hypercube   scipy's LatinHypercube (``samples`` points, rng = ``seed``)
    sobol             Saltelli's scheme as SALib samples it for first and total order indices
                      (``calc_second_order=False``): ``samples * (D + 2)`` points for D factors,
                      scrambled Sobol' sequence seeded with ``seed``; the rows keep SALib's
                      order, which ``SALib.analyze.sobol`` needs.

Common random numbers: draw ``i`` is one plant, run with every controller of the spec.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.stats import norm, qmc

from .spec import CampaignSpec, Parameter

#: keeps Phi^-1 finite when a design puts a point on the cube's face
_EDGE = 1e-12


def problem(spec: CampaignSpec) -> dict:
    """SALib's problem on the unit cube (indices do not depend on the inverse-CDF map)."""
    names = [p.name for p in spec.factors]
    return {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}


def unit_points(spec: CampaignSpec) -> np.ndarray:
    """(draws, factors) points in [0, 1)."""
    d = len(spec.factors)
    if spec.design == "monte-carlo":
        return np.random.default_rng(spec.seed).random((spec.samples, d))
    if spec.design == "latin-hypercube":
        return qmc.LatinHypercube(d=d, rng=spec.seed).random(spec.samples)
    from SALib.sample import sobol

    with warnings.catch_warnings():
        # SALib accepts any N; a power of 2 only balances the sequence better (README)
        warnings.filterwarnings("ignore", message="The balance properties of Sobol")
        return sobol.sample(problem(spec), spec.samples, calc_second_order=False,
                            seed=spec.seed)


def transform(parameter: Parameter, u: np.ndarray) -> np.ndarray:
    """Values of ``parameter`` at unit coordinates ``u`` (int64 for integers)."""
    if parameter.dist == "uniform":
        low, high = parameter.args
        return low + u * (high - low)
    if parameter.dist == "normal":
        mean, std = parameter.args
        return mean + std * norm.ppf(np.clip(u, _EDGE, 1 - _EDGE))
    if parameter.dist == "truncnormal":
        return parameter.frozen().ppf(u)
    if parameter.dist == "lognormal":
        mu, sigma = parameter.args
        return np.exp(mu + sigma * norm.ppf(np.clip(u, _EDGE, 1 - _EDGE)))
    if parameter.dist == "integers":
        low, high = parameter.args
        return np.minimum(low + np.floor(u * (high - low)), high - 1).astype(np.int64)
    raise ValueError(f"{parameter.name}: no distribution to draw from")


def draws(spec: CampaignSpec) -> list[dict[str, float | int]]:
    """One dict ``{parameter name: value}`` per draw, in design order."""
    u = unit_points(spec)
    columns = {p.name: transform(p, u[:, j]).tolist() for j, p in enumerate(spec.factors)}
    return [{name: values[i] for name, values in columns.items()} for i in range(len(u))]
