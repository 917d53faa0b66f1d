"""The plant FMU alone in fmpy: a constant 60 N on every actuator for 1 s (hysteresis off)."""

import numpy as np
from fmpy import simulate_fmu

# a constant push of 60 N on every actuator, from the initial bent arm (1 ms steps)
tau = np.array([(0.0, 60.0, 60.0, 60.0)],
               dtype=[("time", float), ("tau[1]", float), ("tau[2]", float), ("tau[3]", float)])
result = simulate_fmu("fmus/SoftArmPlant.fmu", stop_time=1.0, output_interval=1e-3,
                      input=tau, output=["q[1]", "q[2]", "q[3]", "tip[3]"],
                      start_values={"hysteresis": False})
print(f"q(1 s) = {[round(float(result[f'q[{i}]'][-1]), 5) for i in (1, 2, 3)]} m")
# at rest and straight, each spring carries the push less a third of half the weight:
# K q = tau - m g0 / 6 (G = dU/dq, U = m g0 L / 2 for the straight arm)
print(f"expected (tau - m g0/6) / K = {(60.0 - 0.13 * 9.81 / 6) / 1700:.5f} m")
