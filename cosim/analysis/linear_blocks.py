"""The co-simulation blocks as python-control nonlinear I/O systems, built from the FMU code.

One source of truth: every block of a :class:`~cosim.runtime.system.SystemSpec` becomes a
``control.nlsys`` by instantiating the *FMU's own slave class* (``components/fmus/<Model>.py``,
the script the FMU is built from) with the component's parameter values set by FMI variable
name, and running its ``exitInitializationMode`` (validation, construction of the law
objects). The nlsys then calls back into that instance:

    outputs   the slave's ``compute_outputs()`` after its inputs (and state) are written: the
              exact code that answers ``fmi2GetReal`` in the FMU, saturation included;
    states    the right-hand side of the model code the FMU integrates:
              SoftArmPlant        ``SoftArmModel.derivative`` (q, qd and, with hysteresis, h;
                                  ``SectionedArmModel.derivative`` for n sections)
              HighGainObserver    ``HighGainObserver.derivative`` (``SectionedObserver``)
              AdaptivePassivity   the generator of the FMU step ``controller.advance``, which is
                                  the exact flow of ``theta' = -sigma theta + c(inputs)`` with the
                                  inputs held; the rate is recovered from one step (see
                                  :func:`_adaptive_rate`), nothing of the law is re-typed
              the others          no state (static laws; the trajectory in hold mode is constant)

Arms of n sections. A family's FMU (``SoftArmPlant_2s``, ...) is the same block with
``sections = n``: blocks are chosen by block name (``registry.block_name``) and size every
vector from the slave's ``actuators`` (3n): plant states q, qd, h of 3n actuators, observer
q_hat, qd_hat, the adaptive estimates theta_hat (6n). One code path serves every n.

Signal names. python-control names are the FMI names with ``[i]`` written ``_i``:
``q[1] -> q_1``, ``theta_hat[6] -> theta_hat_6``, scalars unchanged (:func:`pc_name`);
:func:`name_map` gives the inverse per block and refuses FMI names that would collide under
this map. A connection ``plant.q[1] -> controller.q[1]`` is therefore the interconnect spec
``["controller.q_1", "plant.q_1"]``. States carry the names of the FMU variables that hold
them (plant ``q_1 .. h_3``, observer ``q_hat_1 ..``, adaptive ``theta_hat_1 ..``).

States that a configuration switches off are not states of its linear model: the plant's h
without hysteresis, and the passivity law's theta_hat (the adaptive law with gamma = sigma =
0, whose estimates are constants).

Hysteresis (Bouc-Wen, not differentiable at qd = 0). The plant's h states are kept only when
the plant has hysteresis on. Then ``hysteresis`` chooses the model of h:
    "loading"    h' on the loading branch sgn(qd h) = +1 (the branch on which the arm arrives
                 at a set-point when driven there monotonically), smooth in a neighbourhood;
    "unloading"  the branch sgn(qd h) = -1 (motion reversed);
    "frozen"     h held at its operating value (no h states; H is a constant force).
Each branch is the model's own rate: Bouc-Wen is homogeneous of degree one in qd on a branch,
so ``h' = qd * dh'/dqd`` with the slope from ``hysteresis.bouc_wen_slopes`` evaluated on that
branch. At h = 0 both branches coincide (slope alpha).

Measurement noise is an exogenous input with nominal value 0: the Sensor block is built with
``noise_std = 0`` (y = q), which is its linearisation.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field

import control
import numpy as np

from cosim.runtime.registry import block_name, model_name, slave_class
from cosim.runtime.system import ComponentSpec
from softarm.hysteresis import bouc_wen_rate, bouc_wen_slopes
from softarm.registry import variants

LOADING, UNLOADING, FROZEN = "loading", "unloading", "frozen"
HYSTERESIS_MODES = (LOADING, UNLOADING, FROZEN)

_INDEXED = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\[(\d+)\]$")


# ---------------------------------------------------------------------------- signal names
def pc_name(fmi: str) -> str:
    """python-control signal name of an FMI variable: ``q[1] -> q_1``, scalars unchanged."""
    m = _INDEXED.match(fmi)
    return f"{m.group(1)}_{m.group(2)}" if m else fmi


def name_map(fmi_names: list[str], where: str) -> dict[str, str]:
    """pc -> FMI for a block's variables; ValueError if two FMI names map to one pc name."""
    out: dict[str, str] = {}
    for n in fmi_names:
        p = pc_name(n)
        if p in out and out[p] != n:
            raise ValueError(f"{where}: FMI variables {out[p]!r} and {n!r} both map to the "
                             f"python-control name {p!r}")
        out[p] = n
    return out


# ---------------------------------------------------------------------------- FMU slaves
def fmu_model(comp: ComponentSpec) -> str:
    """The FMU model name of a component (``SoftArmPlant`` for ``fmus/SoftArmPlant.fmu``,
    ``SoftArmPlant_2s`` for the two-section family's)."""
    return model_name(comp.fmu)


def fmu_block(comp: ComponentSpec) -> str:
    """The block a component is, whatever its family (``SoftArmPlant`` for
    ``SoftArmPlant_2s``): the linear models are chosen by it."""
    return block_name(comp.fmu)


def make_slave(model: str, instance: str, parameters: dict):
    """An initialised instance of the FMU's slave class with ``parameters`` (FMI names)."""
    slave = slave_class(model)(instance_name=instance)
    slave.enter_initialization_mode()  # the FMI calling sequence, which the class enforces
    by_name = {v.name: v for v in slave.vars.values()}
    for name, value in parameters.items():
        if name not in by_name:
            raise KeyError(f"{instance}: the FMU {model} has no variable {name!r}")
        var = by_name[name]
        kind = type(var).__name__
        var.setter(bool(value) if kind == "Boolean" else int(value) if kind == "Integer"
                   else float(value))
    slave.exit_initialization_mode()
    if slave.last_error is not None:
        raise ValueError(f"{instance} ({model}): {slave.last_error[1]}")
    return slave


def _variables(slave, causality: str) -> list:
    return [v for v in slave.vars.values()
            if v.causality is not None and v.causality.name == causality
            and type(v).__name__ == "Real"]


# ---------------------------------------------------------------------------- blocks
@dataclass
class Block:
    """One component as a continuous-time python-control system.

    Attributes:
        name, fmu: instance and FMU model names (``fmu`` with its family: ``SoftArmPlant_2s``;
            :attr:`kind` is the block, ``SoftArmPlant``).
        slave: the FMU slave instance the callbacks run.
        inputs, outputs, states: FMI names (python-control names via :func:`pc_name`).
        system: the ``control.nlsys`` (name = instance name).
        x0: nominal state (initial guess of the operating point search).
        fixed: state index -> value held by the operating point search (hysteresis h).
        notes: how the block was modelled (for reports).
    """

    name: str
    fmu: str
    slave: object
    inputs: list[str]
    outputs: list[str]
    states: list[str]
    system: control.NonlinearIOSystem
    x0: np.ndarray
    fixed: dict[int, float] = field(default_factory=dict)
    notes: str = ""

    @property
    def kind(self) -> str:
        """The block this FMU is, for any number of sections (``SoftArmPlant``)."""
        return block_name(self.fmu)

    @property
    def actuators(self) -> int:
        """The number of actuators of the arm the block serves (3 per section)."""
        return int(getattr(self.slave, "actuators", 3))


class _Adapter:
    """Writes inputs/states into the slave and reads its outputs (the FMU code paths)."""

    def __init__(self, slave, inputs: list, outputs: list) -> None:
        self.slave = slave
        self.in_setters = [v.setter for v in inputs]
        self.out_getters = [v.getter for v in outputs]

    def set_inputs(self, u) -> None:
        for setter, value in zip(self.in_setters, u):
            setter(float(value))

    def read_outputs(self) -> np.ndarray:
        self.slave.compute_outputs()
        return np.array([g() for g in self.out_getters], float)


def _nlsys(name, adapter: _Adapter, states, inputs, outputs,
           write_state: Callable, rate: Callable | None) -> control.NonlinearIOSystem:
    def outfcn(t, x, u, params):
        adapter.set_inputs(u)
        write_state(t, x)
        return adapter.read_outputs()

    for kind, names in (("inputs", inputs), ("outputs", outputs), ("states", states)):
        name_map(names, f"{name} {kind}")  # refuses names that collide under pc_name
    kwargs = dict(name=name, inputs=[pc_name(n) for n in inputs],
                  outputs=[pc_name(n) for n in outputs], dt=0)
    if states:
        def updfcn(t, x, u, params):
            adapter.set_inputs(u)
            write_state(t, x)
            return np.asarray(rate(t, x), float)

        return control.nlsys(updfcn, outfcn, states=[pc_name(n) for n in states], **kwargs)
    return control.nlsys(None, outfcn, **kwargs)


def branch_rate(qd, h, alpha, beta, gamma, branch: str) -> list[float]:
    """Bouc-Wen h' on one loading branch, continued smoothly across qd = 0.

    On a branch sgn(qd h) is constant and the rate is homogeneous of degree one in qd, so
    ``h' = qd * s(h)`` with ``s`` the model's slope dh'/dqd there (``bouc_wen_slopes`` at a
    velocity of the branch's sign). At h = 0 the branches coincide (s = alpha).
    """
    sign = 1.0 if branch == LOADING else -1.0
    probe = [sign * (math.copysign(1.0, hi) if hi != 0 else 1.0) for hi in h]
    slopes, _ = bouc_wen_slopes(probe, list(h), alpha, beta, gamma)
    return [v * s for v, s in zip(qd, slopes)]


def path_hysteresis(q_from, q_to, alpha, beta, gamma, n: int = 2000) -> np.ndarray:
    """The hysteresis force reached by moving each actuator monotonically from ``q_from`` to
    ``q_to`` (m), starting from h = 0: the model's rate integrated at unit speed (Bouc-Wen is
    rate-independent), by RK4 in n steps."""
    q_from, q_to = np.asarray(q_from, float), np.asarray(q_to, float)
    stroke = np.abs(q_to - q_from)
    speed = np.sign(q_to - q_from).tolist()
    h = np.zeros(q_from.size)
    dt = stroke / n

    def f(hv):
        return np.array(bouc_wen_rate(speed, hv.tolist(), alpha, beta, gamma))

    for _ in range(n):
        k1 = f(h)
        k2 = f(h + 0.5 * dt * k1)
        k3 = f(h + 0.5 * dt * k2)
        k4 = f(h + dt * k3)
        h = h + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return h


def vector_names(name: str, size: int) -> list[str]:
    """FMI names ``name[1] .. name[size]``."""
    return [f"{name}[{i}]" for i in range(1, size + 1)]


def bouc_wen_constants(model) -> tuple[list[float], list[float], list[float]]:
    """(alpha, beta, gamma) per actuator of a plant model: ``SoftArmModel``'s ArmParameters
    (3 actuators) or ``SectionedArmModel``'s SectionedArm (3 per section)."""
    p = model.params
    if hasattr(p, "per_actuator"):  # a SectionedArm
        return tuple(p.per_actuator(n).tolist() for n in ("alpha_h", "beta_h", "gamma_h"))
    return p.alpha_h.tolist(), p.beta_h.tolist(), p.gamma_h.tolist()


def plant_block(comp: ComponentSpec, hysteresis: str = LOADING, h_star=None) -> Block:
    """SoftArmPlant (any family): states q, qd (and h with hysteresis on, unless frozen), each
    as wide as the slave's actuators (3 per section)."""
    if hysteresis not in HYSTERESIS_MODES:
        raise ValueError(f"hysteresis = {hysteresis!r} must be one of {HYSTERESIS_MODES}")
    slave = make_slave(fmu_model(comp), comp.name, comp.parameters)
    model = slave.model
    N = int(slave.actuators)
    inputs, outputs = _variables(slave, "input"), _variables(slave, "output")
    adapter = _Adapter(slave, inputs, outputs)
    with_h = bool(model.params.hysteresis) and hysteresis != FROZEN
    h_fix = np.array(slave.h0 if h_star is None else h_star, float).reshape(N)
    state_names = (vector_names("q", N) + vector_names("qd", N)
                   + (vector_names("h", N) if with_h else []))
    bw = bouc_wen_constants(model)

    def write_state(t, x):
        slave.q[:], slave.qd[:] = x[0:N], x[N:2 * N]
        slave.h[:] = x[2 * N:3 * N] if with_h else h_fix

    def rate(t, x):
        full = np.concatenate([x[0:2 * N], x[2 * N:3 * N] if with_h else h_fix])
        dx = model.derivative(full, slave.tau.copy())
        if not with_h:
            return dx[:2 * N]
        return [*dx[:2 * N], *branch_rate(full[N:2 * N], full[2 * N:3 * N], *bw, hysteresis)]

    x0 = np.concatenate([slave.q0, slave.qd0] + ([h_fix] if with_h else []))
    system = _nlsys(comp.name, adapter, state_names, [v.name for v in inputs],
                    [v.name for v in outputs], write_state, rate)
    fixed = {2 * N + i: float(h_fix[i]) for i in range(N)} if with_h else {}
    if not model.params.hysteresis:
        notes = "hysteresis off: no h states (h = h0)"
    elif hysteresis == FROZEN:
        notes = f"hysteresis frozen at h = {h_fix.round(4).tolist()} N (no h states)"
    else:
        notes = (f"Bouc-Wen on the {hysteresis} branch about h = "
                 f"{h_fix.round(4).tolist()} N")
    return Block(comp.name, fmu_model(comp), slave, [v.name for v in inputs],
                 [v.name for v in outputs], state_names, system, x0, fixed, notes)


def _adaptive_rate(slave) -> np.ndarray:
    """theta_hat' of the adaptive controller at its current inputs and estimate.

    ``controller.advance`` is the exact flow over an interval H of the elementwise linear ODE
    theta' = -sigma theta + c with the inputs held: Phi(theta) = a theta + b, a = e^{-sigma H},
    b = (1 - a) c / sigma (H c for sigma = 0). Three evaluations give b = Phi(0) and
    a = (Phi(T) - b) / T (T large, so a carries no cancellation error), and then
    theta' = ((a - 1) theta + b) (-ln a) / ((1 - a) H) = -sigma theta + c exactly (the factor
    tends to 1/H as sigma -> 0). H = 1/max(sigma, 1/s) keeps a well inside (0, 1].
    """
    law = slave.controller
    theta = law.state()
    interval = 1.0 / max(float(np.max(law.sigma)), 1.0)
    big = 1e6
    try:
        law.set_state(np.zeros_like(theta))
        slave.step(0.0, interval)
        b = law.state()
        law.set_state(np.full_like(theta, big))
        slave.step(0.0, interval)
        a = (law.state() - b) / big
    finally:
        law.set_state(theta)
    e = 1.0 - a  # sigma H = -ln(a) = -log1p(-e), a in (0, 1]
    factor = np.ones_like(e)
    leaky = e > 1e-12
    factor[leaky] = -np.log1p(-e[leaky]) / e[leaky]
    return ((a - 1.0) * theta + b) * factor / interval


def controller_block(comp: ComponentSpec) -> Block:
    """A controller FMU (a ``softarm.blocks.ControllerBlock``: its law is ``slave.controller``):
    static law, or adaptive with states theta_hat."""
    slave = make_slave(fmu_model(comp), comp.name, comp.parameters)
    inputs, outputs = _variables(slave, "input"), _variables(slave, "output")
    adapter = _Adapter(slave, inputs, outputs)
    law = getattr(slave, "controller", None)
    if not callable(getattr(law, "state", None)):
        raise ValueError(f"{comp.name}: the FMU {fmu_model(comp)} has no control law "
                         "'controller' with state(): derive it from "
                         "softarm.blocks.ControllerBlock")
    # theta_hat is a state only where it moves: passivity is the adaptive law with
    # gamma = sigma = 0, whose estimates are constants (switched off, not linear-model states)
    adapts = np.any(getattr(law, "gamma", 0.0)) or np.any(getattr(law, "sigma", 0.0))
    n = law.state().size if adapts else 0
    state_names = [f"theta_hat[{i}]" for i in range(1, n + 1)] if n else []

    def write_state(t, x):
        if n:
            law.set_state(np.array(x, float))

    def rate(t, x):
        return _adaptive_rate(slave)

    system = _nlsys(comp.name, adapter, state_names, [v.name for v in inputs],
                    [v.name for v in outputs], write_state, rate if n else None)
    notes = ("adaptive: theta_hat' from the FMU step (exact flow)" if n else "static law")
    return Block(comp.name, fmu_model(comp), slave, [v.name for v in inputs],
                 [v.name for v in outputs], state_names, system, law.state()[:n], {}, notes)


def observer_block(comp: ComponentSpec) -> Block:
    slave = make_slave(fmu_model(comp), comp.name, comp.parameters)
    inputs, outputs = _variables(slave, "input"), _variables(slave, "output")
    adapter = _Adapter(slave, inputs, outputs)
    obs = slave.observer
    N = int(slave.actuators)
    state_names = vector_names("q_hat", N) + vector_names("qd_hat", N)

    def write_state(t, x):
        obs.set_state(np.array(x, float))

    def rate(t, x):
        return obs.derivative(obs.state(), slave.y.copy(), slave.tau.copy(), slave.h.copy())

    system = _nlsys(comp.name, adapter, state_names, [v.name for v in inputs],
                    [v.name for v in outputs], write_state, rate)
    return Block(comp.name, fmu_model(comp), slave, [v.name for v in inputs],
                 [v.name for v in outputs], state_names, system, obs.state(), {},
                 "high-gain observer (model derivative)")


def static_block(comp: ComponentSpec, overrides: dict | None = None, notes: str = "") -> Block:
    """A block without state: trajectory (outputs at time t), sensor, ..."""
    slave = make_slave(fmu_model(comp), comp.name, {**comp.parameters, **(overrides or {})})
    inputs, outputs = _variables(slave, "input"), _variables(slave, "output")
    adapter = _Adapter(slave, inputs, outputs)

    def write_state(t, x):
        if hasattr(slave, "time"):  # the trajectory's clock
            slave.time = float(t)

    system = _nlsys(comp.name, adapter, [], [v.name for v in inputs],
                    [v.name for v in outputs], write_state, None)
    return Block(comp.name, fmu_model(comp), slave, [v.name for v in inputs],
                 [v.name for v in outputs], [], system, np.zeros(0), {}, notes)


def make_block(comp: ComponentSpec, hysteresis: str = LOADING, h_star=None) -> Block:
    """The python-control system of one component, by its FMU's block (any family: the
    blocks size themselves from the slave's ``actuators``)."""
    model, kind = fmu_model(comp), fmu_block(comp)
    if kind == "SoftArmPlant":
        return plant_block(comp, hysteresis, h_star)
    if variants(slave_class(kind)):  # a registered controller (softarm.registry), any family
        return controller_block(comp)
    if kind == "HighGainObserver":
        return observer_block(comp)
    if kind == "Sensor":
        return static_block(comp, {"noise_std": 0.0},
                            "noise is an exogenous input, 0 at the operating point")
    if kind == "TrajectoryGenerator":
        return static_block(comp, notes="reference (constant in hold mode)")
    raise ValueError(f"{comp.name}: no linear model for the FMU {model!r}")


__all__ = ["Block", "make_block", "make_slave", "slave_class", "pc_name", "fmu_block",
           "fmu_model", "vector_names", "bouc_wen_constants", "name_map", "branch_rate",
           "path_hysteresis", "LOADING", "UNLOADING", "FROZEN", "HYSTERESIS_MODES"]
