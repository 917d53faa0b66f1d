"""Checks of the linear analysis against the real thing (``cosim.analysis.stability``).

    run_check / observed_max_step   short real co-simulations (``cosim.runtime.master``) started at
    the
                                    operating point with a small offset of q: does the error
                                    decay or grow, and at which step does that change?
    fmu_check                       the plant FMU's one-step map, differentiated by finite
                                    differences through FMU state save/restore, against the
                                    ZOH discretisation of the model-level linearisation.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from cosim.analysis.stability import PLANT_MODEL, StabilityAnalysis, plant_component, zoh
from cosim.runtime.master import CoSimulationError, Master
from cosim.runtime.system import SystemSpec, vector
from softarm import fmustate

#: relative error level of the rounding floor (excluded from the growth-rate estimate)
FLOOR = 1e-6
#: a run whose error fell by this factor has converged
DECAYED = 1e-3
#: direction of the initial offset of q in the co-simulation checks (excites every mode)
OFFSET_DIRECTION = np.array([1.0, -0.6, 0.8]) / np.linalg.norm([1.0, -0.6, 0.8])


def offset_direction(actuators: int) -> np.ndarray:
    """The unit offset of q for an arm of ``actuators`` (3 per section): section k's three
    entries are :data:`OFFSET_DIRECTION` times 1 + k/2 (k = 0 at the base), so the sections'
    shares differ and every mode is excited; :data:`OFFSET_DIRECTION` for one section."""
    d = np.concatenate([OFFSET_DIRECTION * (1.0 + 0.5 * k) for k in range(actuators // 3)])
    return d / np.linalg.norm(d)


def hold_run_system(a: StabilityAnalysis, offset: float = 1e-5) -> SystemSpec:
    """The analysed system started at its operating point, with the plant's q moved by
    ``offset`` (m) along :data:`OFFSET_DIRECTION`: observer and adaptive estimates start at
    their operating values (the adaptive law's initial estimates are its K_hat, D_hat), and
    the sensor is noise-free (as in the linear model)."""
    system = copy.deepcopy(a.system)
    N = a.actuators
    for comp in system.components:
        b = next(b for b in a.blocks if b.name == comp.name)
        x = a.block_states[comp.name]
        if b.kind == PLANT_MODEL:
            q0 = a.q_star + offset * offset_direction(N)
            h0 = a.h_star if a.h_star is not None else b.slave.h0
            comp.parameters.update(dict(zip(vector("q0", N), q0)))
            comp.parameters.update(dict(zip(vector("qd0", N), x[N:2 * N])))
            comp.parameters.update(dict(zip(vector("h0", N), h0)))
        elif b.kind == "Sensor":
            comp.parameters["noise_std"] = 0.0  # noise is exogenous: zero at the operating point
        elif b.kind == "HighGainObserver":
            comp.parameters.update(dict(zip(vector("q_hat0", N), x[:N])))
            comp.parameters.update(dict(zip(vector("qd_hat0", N), x[N:2 * N])))
        elif b.kind == "AdaptivePassivityController" and x.size == 2 * N:
            law = b.slave.controller
            if np.any(law.sigma) and law.sigma_mode != "zero" or np.any(x < 0):
                continue  # theta_0 is also the leak target / K_hat, D_hat must be >= 0
            comp.parameters.update(dict(zip(vector("K_hat", N), x[:N])))
            comp.parameters.update(dict(zip(vector("D_hat", N), x[N:])))
    return system


@dataclass
class RunCheck:
    """A short real co-simulation from the perturbed operating point."""

    step: float
    ordering: str
    steps: int
    initial_error: float  # largest |q_k+1 - q_k| over the first 5 steps, m
    final_error: float  # largest |q_k+1 - q_k| over the last tenth of the run, m
    observed_rho: float  # per-step growth of the envelope of |q_k+1 - q_k| (second half)
    failed: str | None = None

    @property
    def decayed(self) -> bool:
        """The error fell by three orders of magnitude (or to the rounding floor)."""
        return self.final_error < DECAYED * self.initial_error

    @property
    def converged(self) -> bool:
        """The error decays: envelope growth below 1 per step and smaller at the end, or
        down to the rounding floor."""
        return self.failed is None and (self.decayed or (
            self.observed_rho < 1.0 and self.final_error < self.initial_error))

    @property
    def diverged(self) -> bool:
        """The error grows (envelope growth above 1 per step, or the error ends more than
        twice as large: it may have grown into saturation), or the run failed."""
        return self.failed is not None or not self.decayed and (
            not self.observed_rho < 1.0 or not self.final_error < 2.0 * self.initial_error)


def run_check(a: StabilityAnalysis, step: float, ordering: str, fmu_dir, steps: int = 400,
              offset: float = 1e-5) -> RunCheck:
    """Run the real co-simulation (``cosim.runtime.master``) for ``steps`` communication steps of
    ``step`` s from the operating point with q offset, and measure the error growth."""
    system = hold_run_system(a, offset)
    master = Master(system, fmu_dir, ordering=ordering, step=step, progress=False)
    failed = None
    try:
        result = master.run(stop_time=steps * step)
    except CoSimulationError as exc:
        result, failed = exc.result, str(exc).splitlines()[0]
    # The error measure is the change of q per step, which vanishes at every equilibrium:
    # with hysteresis the perturbed loop settles at a neighbouring equilibrium (h - s q is
    # conserved), so |q - q*| need not go to zero.
    N = a.actuators
    q = result.signal(a.plant, "q", N) if len(result.rows) > 2 else np.full((3, N), np.inf)
    with np.errstate(invalid="ignore", over="ignore"):
        e = np.linalg.norm(np.diff(q, axis=0), axis=1)
    if not np.all(np.isfinite(e)):
        failed = failed or "non-finite plant state"
        e = np.where(np.isfinite(e), e, np.inf)
    tail = e[-max(1, len(e) // 10):]
    e0 = float(np.max(e[:5]))
    # growth of the envelope over the second half of the record that lies above the
    # rounding floor (a fast decay reaches ~1e-16 relative and stays there)
    above = np.nonzero(e > FLOOR * e0)[0]
    n = int(above[-1]) + 1 if above.size else 1
    half = max(2, n // 2)
    w = max(1, n // 20)
    first = np.max(e[half - w:half]) if n > half else np.nan
    last = np.max(e[n - w:n]) if n > w else np.nan
    span = (n - w) - (half - w)
    rho = (last / first) ** (1.0 / span) if span > 0 and first > 0 else math.nan
    return RunCheck(step, ordering, len(e), e0, float(np.max(tail)), float(rho), failed)


def run_length(a: StabilityAnalysis, step: float, ordering: str, min_steps: int = 200,
               max_steps: int = 3000, duration: float = 0.0) -> int:
    """Steps for a run to show its trend: 5 time constants of the predicted spectral
    radius (e^5 growth or decay), at least ``duration`` s, within the bounds."""
    rho = a.spectral_radius(step, ordering)
    n = 5.0 / abs(math.log(rho)) if rho > 0 and rho != 1 else max_steps
    return int(min(max_steps, max(min_steps, n, duration / step)))


def observed_max_step(a: StabilityAnalysis, ordering: str, fmu_dir, lo: float, hi: float,
                      rtol: float = 0.02, duration: float = 0.0, min_steps: int = 200,
                      max_steps: int = 3000) -> float:
    """Largest step at which the real co-simulation still converges, by bisection between a
    converging ``lo`` and a diverging ``hi`` (run lengths from :func:`run_length`)."""
    def converges(h):
        n = run_length(a, h, ordering, min_steps, max_steps, duration)
        return run_check(a, h, ordering, fmu_dir, steps=n).converged

    if not converges(lo):
        return math.nan
    if converges(hi):
        return math.inf
    while hi - lo > rtol * hi:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if converges(mid) else (lo, mid)
    return lo


def fmu_plant_step_jacobian(a: StabilityAnalysis, step: float, fmu_dir,
                            max_step: float | None = None, method: int | None = None,
                            eps_q: float = 1e-7,
                            eps_qd: float = 1e-5, eps_h: float = 1e-5, eps_tau: float = 1e-3):
    """(Phi, Gamma): the plant FMU's one-step map x_{k+1} = F(x_k, tau_k) differentiated at
    the operating point, by central differences of one ``fmi2DoStep`` of ``step`` s.

    Each evaluation restores the saved FMU state (fmi2SetFMUstate): the state at the operating
    point is serialised (fmi2SerializeFMUstate; the project's FMUs serialise their variables
    in the typed format of softarm/fmustate.py), the state variable is perturbed in that
    snapshot, deserialised and set; tau is perturbed through fmi2SetReal. The plant state is
    x = (q, qd, h) when the plant has hysteresis, else (q, qd). ``max_step`` and ``method``
    override the FMU's integration parameters (its cap or ROS2 substep, and the method).
    The saved state carries the step-size proposal too, so every evaluation starts the
    error control alike (at the cap: a fresh plant proposes ``max_step``).
    """
    from cosim.runtime.fmu import FmuInstance

    comp = plant_component(a.system)
    plant_block = next(b for b in a.blocks if b.name == comp.name)
    N = plant_block.actuators
    with_h = len(plant_block.states) == 3 * N
    params = dict(comp.parameters)
    x_star = a.block_states[comp.name]
    params.update(dict(zip(vector("q0", N), x_star[:N])))
    params.update(dict(zip(vector("qd0", N), x_star[N:2 * N])))
    h0 = x_star[2 * N:] if with_h else (a.h_star if a.h_star is not None else np.zeros(N))
    params.update(dict(zip(vector("h0", N), h0)))
    if max_step is not None:
        params["max_step"] = max_step
    if method is not None:
        params["method"] = method
    inst = FmuInstance(a.system.fmu_path(comp, fmu_dir), "plant_fd", logging=False)
    try:
        fmu = inst.fmu
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        inst.set(params)
        fmu.exitInitializationMode()
        tau_names = vector("tau", N)
        inst.set(dict(zip(tau_names, a.tau_star)))
        names = vector("q", N) + vector("qd", N) + (vector("h", N) if with_h else [])
        saved = fmu.getFMUState()
        snapshot = fmustate.decode(bytes(fmu.serializeFMUstate(saved)))
        attrs = [("q", i) for i in range(N)] + [("qd", i) for i in range(N)] + (
            [("h", i) for i in range(N)] if with_h else [])

        def step_from(dx, dtau):
            payload = fmustate.freeze(snapshot.payload)  # a private copy
            for (attr, i), d in zip(attrs, dx):
                payload["variables"][attr][i] += d
            perturbed = dataclasses.replace(snapshot, payload=payload)
            state = fmu.deSerializeFMUstate(fmustate.encode(perturbed))
            fmu.setFMUState(state)
            fmu.freeFMUState(state)
            inst.set(dict(zip(tau_names, a.tau_star + dtau)))
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=step)
            return inst.get(names)

        n = len(attrs)
        eps = [eps_q] * N + [eps_qd] * N + [eps_h] * N
        Phi, Gam = np.zeros((n, n)), np.zeros((n, N))

        def diff(dx, dtau, e):
            return (step_from(dx, dtau) - step_from(-dx, -dtau)) / (2 * e)

        for j in range(n):
            dx = np.zeros(n)
            dx[j] = eps[j]
            Phi[:, j] = diff(dx, np.zeros(N), eps[j])
        for j in range(N):
            dtau = np.zeros(N)
            dtau[j] = eps_tau
            Gam[:, j] = diff(np.zeros(n), dtau, eps_tau)
        fmu.setFMUState(saved)
        fmu.freeFMUState(saved)
    finally:
        inst.close()
    return Phi, Gam


def model_plant_step(a: StabilityAnalysis, step: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd): ZOH discretisation of the model-level plant linearisation (all states)."""
    d = zoh(a.block_linear[a.plant], step)
    return d.A, d.B


def fmu_check(a: StabilityAnalysis, step: float, fmu_dir, max_step: float | None = None,
              method: int | None = None) -> dict:
    """Agreement of the FMU's finite-difference step map with the model-level ZOH map.

    Reported: the largest element-wise difference of [Phi Gamma] relative to the largest
    element of its row block (q, qd, h rows scaled separately), the eigenvalues of both
    one-step matrices, and the largest eigenvalue difference."""
    Phi, Gam = fmu_plant_step_jacobian(a, step, fmu_dir, max_step=max_step, method=method)
    Ad, Bd = model_plant_step(a, step)
    fmu_m, mod_m = np.hstack([Phi, Gam]), np.hstack([Ad, Bd])
    rel = []
    N = a.actuators
    for rows in (slice(0, N), slice(N, 2 * N), slice(2 * N, 3 * N)):
        if rows.start >= fmu_m.shape[0]:
            continue
        ref = np.max(np.abs(mod_m[rows]))
        rel.append(float(np.max(np.abs(fmu_m[rows] - mod_m[rows])) / ref))
    ev_f = np.sort_complex(np.linalg.eigvals(Phi))
    ev_m = np.sort_complex(np.linalg.eigvals(Ad))
    # match eigenvalues greedily by distance
    remaining = list(ev_m)
    diffs = []
    for z in ev_f:
        k = int(np.argmin([abs(z - w) for w in remaining]))
        diffs.append(abs(z - remaining.pop(k)))
    return {"step_s": step, "max_step_s": max_step, "relative_difference": max(rel),
            "relative_difference_rows": rel, "eig_fmu": ev_f, "eig_model": ev_m,
            "max_eig_difference": float(max(diffs)), "Phi": Phi, "Gamma": Gam,
            "Ad": Ad, "Bd": Bd}


__all__ = ["hold_run_system", "RunCheck", "run_check", "run_length", "observed_max_step",
           "fmu_plant_step_jacobian", "model_plant_step", "fmu_check", "OFFSET_DIRECTION",
           "offset_direction"]
