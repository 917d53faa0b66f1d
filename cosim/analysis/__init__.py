"""Linear stability analysis with python-control: linear models of the blocks
(``linear_blocks``), the sampled closed loop and its margins (``stability``), checks against the
FMUs (``stability_checks``) and the report (``stability_report``).
"""
