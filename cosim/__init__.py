"""softarm-cosim tooling: FMU build pipeline and command line (``softarm``)."""
