"""The paper's studies: the loops (``scenarios``), running them and their metrics (``paper``),
the claims report (``report``), figures, the open-loop check (``openloop``) and the integration
convergence check (``convergence``). Stands on ``cosim.runtime``.
"""
