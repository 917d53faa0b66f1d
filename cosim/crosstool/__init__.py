"""Cross-checks in independent FMI hosts: libcosim and Ecos (``hosts``), and the exit-time soak
(``exit_soak``).
"""
