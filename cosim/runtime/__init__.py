"""The co-simulation runtime: one FMU instance (``fmu``), a system of them (``system``), the SSP
files that describe it (``ssp``), the master that steps it (``master``), the FMU build
(``build``), scratch folders (``scratch``) and atomic result files (``outputs``).

Depends on nothing else in ``cosim``: studies, analysis, benchmarks and cross-tool checks stand on
it.
"""
