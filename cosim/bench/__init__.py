"""Benchmarks (scripts that print figures, never timed tests): ``suite`` assembles
``softarm bench``; ``fmi_cost`` measures the FMI floor and the loop; ``jit`` what compiled
kernels buy.
"""
