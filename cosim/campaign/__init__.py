"""Robustness campaigns on Dask: each controller of a study under many uncertain plants.

``softarm campaign SPEC.toml --out DIR [--workers N] [--scheduler ADDRESS] [--resume]``

Modules: ``spec`` (the TOML spec, checked against the loop's FMUs), ``design`` (the draws:
monte-carlo, latin-hypercube, sobol), ``runner`` (one Dask task = one co-simulation of the real
FMUs through :class:`cosim.runtime.master.Master`), ``store`` (results appended as tasks finish),
``summary`` (summary.csv, sobol.csv), ``figures``, ``report`` (report.md), ``cli``, ``bench``.
"""
