"""Linear stability analysis of the studies' closed loops with python-control.

``softarm stability --study N --controller C [--sections K] [--step H] [--out DIR] [--json]``,
or in Python::

    from cosim.analysis.stability import analyse
    a = analyse(1, "kinematic")      # a StabilityAnalysis: python-control objects throughout
    b = analyse(2, "adaptive", sections=2)   # the same for an arm of two sections
    a.closed_loop                    # control.InterconnectedSystem (nonlinear, continuous)
    a.operating_point                # control.OperatingPoint (find_operating_point)
    a.linear                         # control.StateSpace, closed loop at the operating point
    a.loop                           # control.StateSpace L(s), loop broken at the plant input
    a.discrete_loop(1e-3, "jacobi")  # control.StateSpace (dt = step), sampled closed loop

Arms of K sections (``sections=K``): the study's loop of the FMU family ``<Name>_<K>s``
(``scenarios.system(..., sections=K)``), every vector 3K wide (plant q, qd, h; the observer's
q_hat, qd_hat; the adaptive estimates 6K), the hold tip the family trajectory's own (the
paper's scaled by the arm's length), and the loop broken at all 3K plant inputs. K = 1 is
today's analysis exactly (the one-section FMUs).

Method
 1. Blocks (``cosim.analysis.linear_blocks``): every component of the study's :class:`SystemSpec`
 is a
    ``control.nlsys`` that calls the FMU's own slave class; the closed loop is
    ``control.interconnect`` with the system's connections translated 1:1
    (``plant.q[1] -> controller.q[1]`` becomes ``["controller.q_1", "plant.q_1"]``).
 2. Operating point: the trajectory block in hold mode at a tip position (default the paper's
    circle at t = 0, (0, 0.1, 0.147) m); ``control.find_operating_point`` on the closed loop
    (hysteresis forces held at their operating value h*, whose derivative equations are
    implied by qd = 0); ``control.linearize`` with two-sided differences (the mean of eps = +d
    and eps = -d, i.e. central differences: one-sided ones put an O(d) error on bilinear terms
    such as the adaptation law's Y^T r, whose coefficients reach gamma Lambda^2 = 1e9).
 3. Neutral states: combinations n of a block's states with n^T [A B] = 0 (their derivative
    is zero for every state and input perturbation) are conserved quantities that label a
    continuum of equilibria: the hysteresis force at rest (h - s q is conserved), and the
    adaptive D_hat without sigma modification (Y's velocity part is zero at rest). They give
    exact zero poles (z = 1 sampled) whatever the loop does, so they are reported with the
    poles but removed (block by block, by projection) before margins, spectral radii and step
    limits are computed.
 4. Margins: the 3K connections into the plant input ``tau`` are cut; L = -(plant.tau ->
    controller.tau) in the negative-feedback convention. Loop-at-a-time margins per channel
    (``control.stability_margins`` on channel i with the others closed: its polynomial
    method, each crossover it reports checked on the state-space frequency response, and its
    frequency-response method on a 4000-point grid where that check fails or the polynomials
    overflow, as for the long loops of several sections; ``Margins.method``), the MIMO disk
    margin (``control.disk_margins``, balanced skew 0, slycot's mu upper bound) and the peak of
    the largest singular value of S = (I + L)^-1.
 5. Sampled data: every block's linearisation is discretised with zero-order hold at the
    communication step (the master holds every input over a step). ``feedthrough``: the
    blocks' direct terms are solved at the same instant (u_k = P y_k, as the master's
    topological exchange does). ``jacobi``: every block's output is read with the inputs of
    the previous communication point, y_k = C x_k + D u_{k-1} (cosim/runtime/master.py reads all
    outputs, then sets all inputs, then steps), modelled by extra states u_{k-1} on the
    blocks with direct feedthrough; a static controller then acts with a one-step delay,
    while state outputs (plant q, observer q_hat) are not delayed. Both are assembled with
    ``control.interconnect`` from the same connections. The largest stable step is the
    first crossing of spectral radius 1 on a geometric grid, refined by bisection.
    ``plant_map="integrator"`` replaces the plant's exact ZOH map by the linearised step of
    its own integrator (``SoftArmModel.advance_at_cap``, as the FMU runs it): the difference is
    the FMU's integration error, which matters only for the kinematic controller's fast loop.
 6. Hysteresis: see ``cosim.analysis.linear_blocks`` (per loading branch, or frozen). The default
    operating value h* is the force reached by driving each actuator monotonically from the
    plant's q0 (the paper's start) to the set-point, on which the loading branch is active.
 7. Saturation: an actuator force at a bound at the operating point has zero slope there;
    ``saturated_channels`` names such inputs (study 2's PD+FL sits at tau[2] = 0).

Checks against the real co-simulation and the plant FMU: ``cosim.analysis.stability_checks``;
tables,
plots and the command line: ``cosim.analysis.stability_report``.
"""

from __future__ import annotations

import copy
import math
import warnings
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg

from cosim.analysis.linear_blocks import (
    FROZEN,
    HYSTERESIS_MODES,
    LOADING,
    UNLOADING,
    Block,
    bouc_wen_constants,
    fmu_block,
    fmu_model,
    make_block,
    path_hysteresis,
    pc_name,
)
from cosim.runtime.master import FEEDTHROUGH, JACOBI
from cosim.runtime.registry import slave_class
from cosim.runtime.system import Connection, SystemSpec, vector
from cosim.studies import scenarios
from softarm.plant import PlantStateError
from softarm.trajectory import TipPath

ORDERINGS = (FEEDTHROUGH, JACOBI)
ZOH, INTEGRATOR = "zoh", "integrator"
PLANT_MAPS = (ZOH, INTEGRATOR)
DEFAULT_TIP = TipPath().hold_tip  # the paper's circle at t = 0: (0, 0.1, 0.147) m
PLANT_MODEL = "SoftArmPlant"
LINEARIZE_EPS = 1e-6
NEUTRAL_RTOL = 1e-9
#: a sampled loop counts as unstable when its spectral radius exceeds 1 + this
UNSTABLE_RHO = 1e-9
OMEGA = np.geomspace(1e-2, 1e6, 800)  # rad/s, for disk margin, sensitivity and plots


class AnalysisError(RuntimeError):
    """This loop cannot be analysed (the message says why); other loops can."""


class NoOperatingPoint(AnalysisError):
    """The closed loop has no equilibrium that the search finds: nothing to linearise."""


#: how long the closed loop is followed from the first guess when the root search from that
#: guess fails (s): a stable loop is then near its equilibrium, where the search converges
#: (study 2's PD+FL at three sections: residual 8.94 from the guess, 2.2e-13 after 0.3 s)
MARCH_S = 0.3


# ---------------------------------------------------------------------------- system set-up
def analysis_system(study: int, controller: str, tip=None, step: float = 1e-3,
                    sections: int = 1) -> SystemSpec:
    """The study's closed loop for an arm of ``sections`` (``scenarios.system``) with the
    trajectory in hold mode at ``tip`` (m; default: the trajectory's own held tip, the
    paper's circle at t = 0 scaled to the arm, :data:`DEFAULT_TIP` for one section)."""
    system = scenarios.system(study, controller, step=step, sections=sections)
    return hold_at(system, tip)


def default_tip(comp) -> list[float]:
    """The held tip a TrajectoryGenerator component declares by default (m): the paper's
    circle at t = 0, scaled by the arm's length for a family of n sections."""
    slave = slave_class(fmu_model(comp))(instance_name="default_tip")
    return [float(v) for v in slave.tip_hold]


def hold_at(system: SystemSpec, tip=None) -> SystemSpec:
    """A copy of ``system`` whose TrajectoryGenerator components hold the tip ``tip`` (m;
    None: each component's default, :func:`default_tip`)."""
    system = copy.deepcopy(system)
    for comp in system.components:
        if fmu_block(comp) == "TrajectoryGenerator":
            held = default_tip(comp) if tip is None else [float(v) for v in tip]
            comp.parameters["hold"] = True
            comp.parameters.update(dict(zip(vector("tip_hold"), held)))
    return system


def plant_component(system: SystemSpec):
    plants = [c for c in system.components if fmu_block(c) == PLANT_MODEL]
    if len(plants) != 1:
        raise ValueError(f"system {system.name!r} must have exactly one {PLANT_MODEL}")
    return plants[0]


def plant_actuators(system: SystemSpec) -> int:
    """The number of actuators of the system's plant: 3 per section of its family."""
    return 3 * int(slave_class(fmu_model(plant_component(system))).sections)


def plant_input_connections(system: SystemSpec) -> list[Connection]:
    """The connections into the plant's tau[1..3n] (where the loop is broken), in order."""
    plant = plant_component(system).name
    names = vector("tau", plant_actuators(system))
    found = {c.input: c for c in system.connections if c.target == plant}
    missing = [n for n in names if n not in found]
    if missing:
        raise ValueError(f"{system.name}: plant inputs {missing} are not connected")
    return [found[n] for n in names]


def pc_connections(system: SystemSpec, skip=()) -> list[list[str]]:
    """``interconnect`` connection specs translated from the system's connections."""
    skip = set(skip)
    return [[f"{c.target}.{pc_name(c.input)}", f"{c.source}.{pc_name(c.output)}"]
            for c in system.connections if c not in skip]


# ---------------------------------------------------------------------------- linear algebra
def central_linearize(sys_, x, u, eps: float = LINEARIZE_EPS) -> control.StateSpace:
    """``control.linearize`` two-sided (mean of eps = +d and -d: central differences), with
    the system's signal names kept."""
    plus = control.linearize(sys_, x, u, eps=eps)
    minus = control.linearize(sys_, x, u, eps=-eps)
    mats = [(getattr(plus, m) + getattr(minus, m)) / 2 for m in "ABCD"]
    return control.ss(*mats, name=sys_.name, inputs=sys_.input_labels,
                      outputs=sys_.output_labels, states=sys_.state_labels, dt=0)


def neutral_basis(A: np.ndarray, B: np.ndarray, rtol: float = NEUTRAL_RTOL) -> np.ndarray:
    """Orthonormal basis (columns) of {n : n^T [A B] = 0}, rows of [A B] normalised first."""
    n = A.shape[0]
    if n == 0:
        return np.zeros((0, 0))
    M = np.hstack([A, B])
    scale = np.linalg.norm(M, axis=1)
    tiny = scale <= rtol * scale.max()  # zero rows up to the linearisation's rounding
    M[tiny] = 0.0
    scale[tiny] = 1.0
    m = scipy.linalg.null_space((M / scale[:, None]).T, rcond=rtol)
    if m.shape[1] == 0:
        return np.zeros((n, 0))
    return scipy.linalg.orth(m / scale[:, None])


def reduce_block(lin: control.StateSpace, N: np.ndarray) -> control.StateSpace:
    """The block restricted to the complement of its neutral directions N."""
    if N.shape[1] == 0:
        return lin
    Q = scipy.linalg.null_space(N.T)
    return control.ss(Q.T @ lin.A @ Q, Q.T @ lin.B, lin.C @ Q, lin.D, name=lin.name,
                      inputs=lin.input_labels, outputs=lin.output_labels,
                      states=[f"z{i + 1}" for i in range(Q.shape[1])], dt=lin.dt)


def zoh(lin: control.StateSpace, step: float) -> control.StateSpace:
    """Zero-order-hold discretisation at ``step`` (s), names kept: python-control's
    ``StateSpace.sample`` (scipy's ``cont2discrete``, the matrix exponential of
    ``[[A, B], [0, 0]] step``)."""
    return lin.sample(step, method="zoh", name=lin.name, copy_names=True)


def jacobi_block(d: control.StateSpace) -> control.StateSpace:
    """Output read with the previous inputs: y_k = C x_k + D u_{k-1} (extra states u_{k-1}
    for the inputs with direct feedthrough)."""
    feed = [j for j in range(d.ninputs) if np.any(d.D[:, j] != 0)]
    if not feed:
        return d
    n, m, k = d.nstates, d.ninputs, len(feed)
    E = np.zeros((k, m))
    E[range(k), feed] = 1.0
    A = np.block([[d.A, np.zeros((n, k))], [np.zeros((k, n + k))]])
    B = np.vstack([d.B, E])
    C = np.hstack([d.C, d.D[:, feed]])
    D = d.D.copy()
    D[:, feed] = 0.0
    states = list(d.state_labels) + [f"{d.input_labels[j]}_prev" for j in feed]
    return control.ss(A, B, C, D, name=d.name, inputs=d.input_labels,
                      outputs=d.output_labels, states=states, dt=d.dt)


def spectral_radius(sys_: control.StateSpace) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(sys_.A)))) if sys_.nstates else 0.0


def finite(x):
    """JSON-friendly float: inf and nan become None."""
    x = float(x)
    return x if math.isfinite(x) else None


def advance_at_cap(model, y, tau, step: float) -> np.ndarray:
    """The plant model's state after ``step`` s with tau held, in equal internal steps of
    its method at the cap ``max_step``: ``SoftArmModel.advance_at_cap``; for the n-section
    ``SectionedArmModel`` its kernels started at the cap (``h_start = max_step``), which take
    those equal steps wherever the error estimate is negligible, as near an equilibrium (a
    rejected step there is a RuntimeError: the map would not be the cap's)."""
    if hasattr(model, "advance_at_cap"):
        return np.array(model.advance_at_cap(list(map(float, y)), list(map(float, tau)),
                                             step))
    x = np.array(y, float)
    _, _, rejected = model.advance_array(x, np.asarray(tau, float), step, model.max_step)
    if rejected:
        raise AnalysisError(f"the plant's step of {step} s near the operating point rejected "
                           f"{rejected} internal steps: not the map at the cap")
    return x


# ---------------------------------------------------------------------------- the analysis
#: the frequency grid (rad/s) of the frequency-response margins (``method="frd"``): 4000
#: points, on which the one-section loops' margins agree with the polynomial method's to
#: five digits
MARGIN_OMEGA = np.geomspace(1e-2, 1e6, 4000)
MARGIN_METHODS = ("auto", "poly", "frd")
#: a polynomial-method crossover is accepted when L_i there is within this of where it
#: should be (|L| = 1 at a gain crossover, L real and negative at a phase crossover)
POLY_CHECK_RTOL = 1e-3


@dataclass
class Margins:
    """Loop-at-a-time margins of one actuator channel (the others closed)."""

    channel: int
    gain_margin: float  # upward gain factor to instability (inf: none)
    gain_margin_db: float
    lower_gain_margin: float  # downward factor (< 1) to instability (0: none)
    phase_margin_deg: float  # inf: no gain crossover
    delay_margin_s: float  # smallest pm/wc over the gain crossovers
    crossover_rad_s: float  # gain crossover with the smallest delay margin
    stability_margin: float  # smallest distance of L_i(jw) to -1
    method: str = "poly"  # how the crossings were found: "poly" or "frd" (channel_margins)

    def as_dict(self) -> dict:
        return {"gain_margin": finite(self.gain_margin),
                "gain_margin_db": finite(self.gain_margin_db),
                "lower_gain_margin": finite(self.lower_gain_margin),
                "phase_margin_deg": finite(self.phase_margin_deg),
                "delay_margin_s": finite(self.delay_margin_s),
                "crossover_rad_s": finite(self.crossover_rad_s),
                "stability_margin": finite(self.stability_margin),
                "method": self.method}


def _response(Li: control.StateSpace, w) -> np.ndarray:
    """L_i at the frequencies w (rad/s): s = jw, or z = e^{jw dt} for a sampled loop."""
    w = np.atleast_1d(np.asarray(w, float))
    if w.size == 0:
        return np.zeros(0, complex)
    x = np.exp(1j * w * Li.dt) if Li.isdtime(strict=True) else 1j * w
    return np.asarray(Li(x, warn_infinite=False)).reshape(-1)


def _poly_margins(Li: control.StateSpace):
    """``control.stability_margins`` by its default method ("best": the polynomial one, and
    for a sampled loop its own frequency-response fallback where it expects the polynomials
    to be inaccurate), or None where that fails: it converts L_i to a transfer function,
    whose coefficients overflow or lose the crossings for the long loops of several sections
    (study 4 at two sections: 42 states, poles up to 3e4 1/s). Each crossover it reports is
    checked on the state-space frequency response."""
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            r = control.stability_margins(Li, returnall=True)  # "best": poly, as always
    except (np.linalg.LinAlgError, ValueError, FloatingPointError, OverflowError):
        return None
    gm, pm, sm, wpc, wgc, wms = (np.atleast_1d(np.asarray(v)) for v in r)
    if not all(np.all(np.isfinite(v)) for v in (pm, sm, wpc, wgc, wms)):
        return None
    gain = np.abs(_response(Li, wgc))
    if np.any(np.abs(gain - 1.0) > POLY_CHECK_RTOL):
        return None
    phase = _response(Li, wpc[wpc > 0])
    if np.any(np.abs(phase.imag) > POLY_CHECK_RTOL * np.abs(phase)) or np.any(phase.real > 0):
        return None
    return r


def _frd_margins(Li: control.StateSpace, omega=MARGIN_OMEGA):
    """``control.stability_margins`` on L_i's frequency response over ``omega`` (below the
    Nyquist frequency of a sampled loop): crossings on the grid, refined by root finding on
    its spline; crossings outside the grid are not found."""
    omega = np.asarray(omega, float)
    if Li.isdtime(strict=True):
        omega = omega[omega < math.pi / Li.dt]
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        return control.stability_margins(control.frd(Li, omega), returnall=True)


def channel_margins(L: control.StateSpace, i: int, method: str = "auto") -> Margins:
    """Margins of channel i of the MIMO loop L with the other channels closed (unit negative
    feedback). ``method``: "poly" (python-control's polynomial method, exact crossings),
    "frd" (its frequency-response method on :data:`MARGIN_OMEGA`), "auto" (poly, and frd
    where poly fails or a crossing it reports does not check out on the state-space
    response: the loops of several sections)."""
    if method not in MARGIN_METHODS:
        raise ValueError(f"method = {method!r} must be one of {MARGIN_METHODS}")
    Li = channel_loop(L, i)
    found = None if method == "frd" else _poly_margins(Li)
    if found is None and method == "poly":
        raise ValueError(f"channel {i + 1}: the polynomial margin method fails on this loop "
                         f"({Li.nstates} states): use method='frd'")
    used = "poly" if found is not None else "frd"
    if found is None:
        found = _frd_margins(Li)
    gm, pm, sm, wpc, wgc, wms = found
    gm, pm, wgc = np.atleast_1d(gm), np.atleast_1d(pm), np.atleast_1d(wgc)
    gm = gm[np.isfinite(gm) & (gm > 0)]
    gain = float(np.min(gm[gm > 1])) if np.any(gm > 1) else math.inf
    lower = float(np.max(gm[gm < 1])) if np.any(gm < 1) else 0.0
    if pm.size:
        with np.errstate(divide="ignore", invalid="ignore"):
            delays = np.where(pm > 0, np.deg2rad(pm) / wgc, 0.0)
        k = int(np.argmin(delays))
        delay, wc, phase = float(delays[k]), float(wgc[k]), float(np.min(pm))
    else:
        delay = phase = wc = math.inf
    smin = float(np.min(sm)) if np.size(sm) else math.inf
    return Margins(i + 1, gain, 20 * math.log10(gain) if gain < math.inf else math.inf,
                   lower, phase, delay, wc, smin, used)


def channel_loop(L: control.StateSpace, i: int) -> control.StateSpace:
    """SISO loop of channel i with the other channels of L closed by unit negative feedback."""
    K = np.eye(L.ninputs)
    K[i, i] = 0.0
    closed = control.feedback(L, control.ss([], [], [], K, dt=L.dt), sign=-1)
    return closed[i, i]


@dataclass
class StabilityAnalysis:
    """Everything the analysis computed, as python-control objects (see the module doc)."""

    system: SystemSpec
    blocks: list[Block]
    closed_loop: control.InterconnectedSystem
    operating_point: control.OperatingPoint
    linear: control.StateSpace
    block_linear: dict[str, control.StateSpace]
    block_neutral: dict[str, np.ndarray]
    reduced: dict[str, control.StateSpace]
    block_states: dict[str, np.ndarray]
    block_inputs: dict[str, np.ndarray]
    hysteresis: str
    h_star: np.ndarray | None
    study: int | None = None
    controller: str | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    # -- operating point ---------------------------------------------------------------
    @property
    def plant(self) -> str:
        return plant_component(self.system).name

    @property
    def actuators(self) -> int:
        """The plant's number of actuators, 3 per section."""
        return next(b for b in self.blocks if b.name == self.plant).actuators

    @property
    def sections(self) -> int:
        return self.actuators // 3

    @property
    def q_star(self) -> np.ndarray:
        """The plant's actuator lengths at the operating point, m."""
        return self.block_states[self.plant][:self.actuators].copy()

    @property
    def tau_star(self) -> np.ndarray:
        return self.block_inputs[self.plant][:self.actuators].copy()

    def saturated_channels(self) -> list[str]:
        """Plant inputs at a force bound of their controller at the operating point."""
        found = []
        for c in plant_input_connections(self.system):
            b = next(b for b in self.blocks if b.name == c.source)
            sat = getattr(getattr(b.slave, "controller", None), "saturation", None)
            if sat is None:
                continue
            i = int(c.output.split("[")[1].rstrip("]")) - 1
            value = self.block_inputs[self.plant][i]
            if np.isclose(value, sat.tau_min[i]) or np.isclose(value, sat.tau_max[i]):
                found.append(c.input)
        return found

    # -- continuous closed loop ----------------------------------------------------------
    def poles(self) -> np.ndarray:
        """All poles of the linearised continuous closed loop (neutral ones included)."""
        return np.sort_complex(np.linalg.eigvals(self.linear.A))

    @property
    def neutral_count(self) -> int:
        return int(sum(N.shape[1] for N in self.block_neutral.values()))

    def reduced_loop(self, discrete_step: float | None = None, ordering: str = FEEDTHROUGH,
                     plant_map: str = ZOH) -> control.StateSpace:
        """The closed loop without neutral states: continuous, or sampled at a step."""
        key = ("loop", discrete_step, ordering, plant_map)
        if key not in self._cache:
            self._cache[key] = self.reduced_loop_uncached(discrete_step, ordering, plant_map)
        return self._cache[key]

    def reduced_loop_uncached(self, step: float | None, ordering: str = FEEDTHROUGH,
                              plant_map: str = ZOH) -> control.StateSpace:
        return control.interconnect(self._blocks(step, ordering, plant_map),
                                    connections=pc_connections(self.system), inplist=[],
                                    outlist=[], check_unused=False,
                                    name=f"{self.system.name}_closed")

    def closed_matrix(self, step: float | None, ordering: str = FEEDTHROUGH,
                      plant_map: str = ZOH, radius: bool = False):
        """The closed-loop state matrix by direct algebra on the blocks, with the wiring
        (``connect_map``) of ``control.interconnect``: u = P y, y = C x + D u, so
        A_cl = A + B P (I - D P)^-1 C. Equal to ``reduced_loop(...).A`` (tests), without
        interconnect's numerical re-linearisation, for the step scans. ``radius=True``
        returns the spectral radius instead."""
        blocks = self._blocks(step, ordering, plant_map)
        key = ("wiring", step is None, ordering)
        if key not in self._cache:
            ic = control.interconnect(blocks, connections=pc_connections(self.system),
                                      inplist=[], outlist=[], check_unused=False)
            self._cache[key] = np.asarray(ic.connect_map)
        P = self._cache[key]
        A = scipy.linalg.block_diag(*[b.A for b in blocks if b.nstates])
        nx = [b.nstates for b in blocks]
        B = np.zeros((sum(nx), sum(b.ninputs for b in blocks)))
        C = np.zeros((sum(b.noutputs for b in blocks), sum(nx)))
        D = scipy.linalg.block_diag(*[b.D for b in blocks])
        r = c = o = 0
        for b in blocks:
            B[r:r + b.nstates, c:c + b.ninputs] = b.B
            C[o:o + b.noutputs, r:r + b.nstates] = b.C
            r, c, o = r + b.nstates, c + b.ninputs, o + b.noutputs
        Y = np.linalg.solve(np.eye(D.shape[0]) - D @ P, C)
        A_cl = A + B @ P @ Y
        if radius:
            return float(np.max(np.abs(np.linalg.eigvals(A_cl)))) if A_cl.size else 0.0
        return A_cl

    def _blocks(self, step, ordering, plant_map=ZOH):
        if ordering not in ORDERINGS:
            raise ValueError(f"ordering = {ordering!r} must be one of {ORDERINGS}")
        if plant_map not in PLANT_MAPS:
            raise ValueError(f"plant_map = {plant_map!r} must be one of {PLANT_MAPS}")
        lins = [self.reduced[b.name] for b in self.blocks]
        if step is None:
            return lins
        out = []
        for b, lin in zip(self.blocks, lins):
            d = zoh(lin, step)
            if plant_map == INTEGRATOR and b.kind == PLANT_MODEL:
                Phi, Gam = self.plant_integrator_map(step)
                N = self.block_neutral[b.name]
                if N.shape[1]:
                    Q = scipy.linalg.null_space(N.T)
                    Phi, Gam = Q.T @ Phi @ Q, Q.T @ Gam
                d = control.ss(Phi, Gam, d.C, d.D, dt=step, name=d.name,
                               inputs=d.input_labels, outputs=d.output_labels,
                               states=d.state_labels)
            out.append(jacobi_block(d) if ordering == JACOBI else d)
        return out

    def plant_integrator_map(self, step: float, eps_q: float = 1e-7, eps_v: float = 1e-5,
                             eps_h: float = 1e-5, eps_tau: float = 1e-3):
        """(Phi, Gamma): the plant's one-step map as its FMU integrates it near the operating
        point, differentiated there by central differences: ``SoftArmModel.advance_at_cap``
        over ``step`` with tau held (n sections: :func:`advance_at_cap`), i.e. equal steps of
        at most ``max_step`` of the FMU's method. For ROS2 that is its fixed substeps; for the
        error-controlled ROS34PW2 it is what the step-size controller does where its error
        estimate vanishes, as at an equilibrium and on the small excursions that decide
        stability: its steps grow to the cap. With Bouc-Wen states the qd columns are
        one-sided, on the analysed branch (the step crosses qd = 0)."""
        key = ("integrator", step)
        if key in self._cache:
            return self._cache[key]
        b = next(b for b in self.blocks if b.kind == PLANT_MODEL)
        model = b.slave.model
        N = b.actuators
        xs = self.block_states[b.name]
        n = xs.size
        with_h = n == 3 * N
        h0 = xs[2 * N:] if with_h else (self.h_star if self.h_star is not None
                                        else b.slave.h0)
        x_full = np.concatenate([xs[:2 * N], h0])
        tau = self.tau_star

        def F(dx, dtau):
            y = np.concatenate([x_full[:n] + dx, x_full[n:]])
            return np.array(advance_at_cap(model, y, tau + dtau, step)[:n])

        eps = ([eps_q] * N + [eps_v] * N + [eps_h] * N)[:n]
        Phi, Gam = np.zeros((n, n)), np.zeros((n, N))
        for j in range(n):
            d = np.zeros(n)
            d[j] = eps[j]
            if with_h and N <= j < 2 * N:
                sign = 1.0 if self.hysteresis == LOADING else -1.0
                d[j] *= sign * (np.sign(h0[j - N]) or 1.0)
                Phi[:, j] = (F(d, 0.0) - F(0 * d, 0.0)) / d[j]
            else:
                Phi[:, j] = (F(d, 0.0) - F(-d, 0.0)) / (2 * eps[j])
        for j in range(N):
            dt_ = np.zeros(N)
            dt_[j] = eps_tau
            Gam[:, j] = (F(np.zeros(n), dt_) - F(np.zeros(n), -dt_)) / (2 * eps_tau)
        self._cache[key] = (Phi, Gam)
        return Phi, Gam

    def stable_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.reduced_loop().A)

    def is_stable(self) -> bool:
        return bool(np.all(self.stable_poles().real < 0))

    # -- sampled loop ----------------------------------------------------------------------
    def discrete_loop(self, step: float, ordering: str = FEEDTHROUGH,
                      plant_map: str = ZOH) -> control.StateSpace:
        """The sampled closed loop (neutral states removed), dt = step. ``plant_map``: "zoh"
        (exact ZOH of the plant's linearisation) or "integrator" (the linearised step of the
        plant's own integrator, as the FMU runs it)."""
        return self.reduced_loop(step, ordering, plant_map)

    def spectral_radius(self, step: float, ordering: str = FEEDTHROUGH,
                        plant_map: str = ZOH) -> float:
        return spectral_radius(self.discrete_loop(step, ordering, plant_map))

    def max_stable_step(self, ordering: str = FEEDTHROUGH, lo: float = 1e-5, hi: float = 0.2,
                        points: int = 48, rtol: float = 1e-3, plant_map: str = ZOH) -> float:
        """Largest communication step h such that the sampled loop is stable for every step
        up to h (first crossing of spectral radius 1). 0 if the continuous loop is unstable;
        inf if stable on the whole grid [lo, hi] s."""
        key = ("hmax", ordering, lo, hi, points, rtol, plant_map)
        if key in self._cache:
            return self._cache[key]
        if not self.is_stable():
            result = 0.0
        else:
            def unstable(h):
                return self.closed_matrix(h, ordering, plant_map, radius=True) > 1 + UNSTABLE_RHO

            result, below = math.inf, 0.0
            for h in np.geomspace(lo, hi, points):
                if unstable(h):
                    a, b = below, h
                    while b - a > rtol * b:
                        mid = 0.5 * (a + b) if a == 0 else math.sqrt(a * b)
                        a, b = (a, mid) if unstable(mid) else (mid, b)
                    result = a
                    break
                below = h
        self._cache[key] = result
        return result

    # -- margins -------------------------------------------------------------------------
    def loop_transfer(self, discrete_step: float | None = None,
                      ordering: str = FEEDTHROUGH) -> control.StateSpace:
        """L with the loop broken at the plant input, negative-feedback convention:
        u = plant.tau (input), y = the controller's tau (output), L = -(u -> y)."""
        key = ("L", discrete_step, ordering)
        if key not in self._cache:
            cut = plant_input_connections(self.system)
            blocks = self._blocks(discrete_step, ordering)
            G = control.interconnect(
                blocks, connections=pc_connections(self.system, skip=cut),
                inplist=[f"{c.target}.{pc_name(c.input)}" for c in cut],
                outlist=[f"{c.source}.{pc_name(c.output)}" for c in cut],
                check_unused=False)
            dt = 0 if discrete_step is None else discrete_step
            channels = range(1, len(cut) + 1)
            self._cache[key] = control.ss(
                G.A, G.B, -G.C, -G.D, inputs=[f"u_{i}" for i in channels],
                outputs=[f"tau_{i}" for i in channels], states=G.state_labels, dt=dt,
                name=f"{self.system.name}_L")
        return self._cache[key]

    @property
    def loop(self) -> control.StateSpace:
        return self.loop_transfer()

    def _memo(self, key, compute):
        """``compute()`` once per key (the summary and the hysteresis comparison both ask)."""
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    def margins(self, discrete_step: float | None = None,
                ordering: str = FEEDTHROUGH) -> list[Margins]:
        def compute():
            L = self.loop_transfer(discrete_step, ordering)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return [channel_margins(L, i) for i in range(L.ninputs)]

        return self._memo(("margins", discrete_step, ordering), compute)

    def disk_margin(self, omega=OMEGA) -> dict:
        """Balanced (skew 0) MIMO disk margin: alpha, and the gain (dB) and phase (deg) ranges
        it guarantees for simultaneous perturbations of all channels."""
        def compute():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                dm, dgm, dpm = control.disk_margins(self.loop, omega, skew=0.0)
            return {"alpha": float(dm), "gain_db": float(dgm), "phase_deg": float(dpm)}

        return dict(self._memo(("disk_margin", np.asarray(omega).tobytes()), compute))

    def sensitivity_peak(self, omega=OMEGA) -> tuple[float, float]:
        """(max over omega of the largest singular value of S = (I + L)^-1, omega at the max)."""
        def compute():
            L = self.loop
            resp = L(1j * omega)  # (out, in, freq)
            eye = np.eye(L.noutputs)
            peaks = [np.linalg.svd(np.linalg.inv(eye + resp[:, :, k]), compute_uv=False)[0]
                     for k in range(omega.size)]
            k = int(np.argmax(peaks))
            return float(peaks[k]), float(omega[k])

        return self._memo(("sensitivity_peak", np.asarray(omega).tobytes()), compute)

    # -- summary -----------------------------------------------------------------------------
    def summary(self, step: float | None = None) -> dict:
        """The JSON object of ``softarm stability --json``."""
        step = self.system.step if step is None else step
        poles = self.poles()
        reduced = np.sort_complex(self.stable_poles())
        margins = self.margins()
        peak, w_peak = self.sensitivity_peak()
        out = {
            "study": self.study,
            "controller": self.controller,
            "sections": self.sections,
            "system": self.system.name,
            "step_s": step,
            "hold_tip": self._hold_tip(),
            "hysteresis": self.hysteresis,
            "h_star": None if self.h_star is None else self.h_star.tolist(),
            "operating_point_q": self.q_star.tolist(),
            "operating_point_tau": self.tau_star.tolist(),
            "saturated_inputs": self.saturated_channels(),
            "stable": self.is_stable(),
            "poles": [[float(p.real), float(p.imag)] for p in poles],
            "neutral_poles": self.neutral_count,
            "poles_without_neutral": [[float(p.real), float(p.imag)] for p in reduced],
            "margins": {f"tau[{m.channel}]": m.as_dict() for m in margins},
            "disk_margin": self.disk_margin(),
            "sensitivity_peak": peak,
            "sensitivity_peak_rad_s": w_peak,
            "spectral_radius": {o: self.spectral_radius(step, o) for o in ORDERINGS},
            "max_stable_step_s": {o: finite(self.max_stable_step(o)) for o in ORDERINGS},
            "max_stable_step_integrator_s": {
                o: finite(self.max_stable_step(o, plant_map=INTEGRATOR)) for o in ORDERINGS},
            "sampled_margins": {
                o: {f"tau[{m.channel}]": m.as_dict() for m in self.margins(step, o)}
                for o in ORDERINGS},
            "blocks": {b.name: b.notes for b in self.blocks},
        }
        return out

    def _hold_tip(self):
        for c in self.system.components:
            if fmu_block(c) == "TrajectoryGenerator":
                return [c.parameters.get(n) for n in vector("tip_hold")]
        return None


def pole_table(poles) -> list[tuple[complex, float, float, float]]:
    """(pole, natural frequency rad/s, damping ratio, time constant s) per pole (upper half)."""
    rows = []
    for p in poles:
        if p.imag < -1e-9 * max(1.0, abs(p)):
            continue
        wn = abs(p)
        zeta = -p.real / wn if wn > 0 else math.nan
        tc = -1.0 / p.real if p.real != 0 else math.inf
        rows.append((complex(p), wn, zeta, tc))
    return rows


# ---------------------------------------------------------------------------- entry points
def _signals(blocks: list[Block], system: SystemSpec, states: dict[str, np.ndarray]):
    """Every block's input vector at the given states (outputs propagated through the
    connections, as the master's initial exchange does)."""
    index_in = {b.name: {n: i for i, n in enumerate(b.inputs)} for b in blocks}
    index_out = {b.name: {n: i for i, n in enumerate(b.outputs)} for b in blocks}
    u = {b.name: np.zeros(len(b.inputs)) for b in blocks}
    for _ in range(len(blocks) + 1):
        y = {b.name: np.atleast_1d(b.system.output(0.0, states[b.name], u[b.name]))
             for b in blocks}
        for c in system.connections:
            u[c.target][index_in[c.target][c.input]] = y[c.source][index_out[c.source][c.output]]
    return u


def _nearest_estimates(closed, blocks, system, xs, slices, residual, scale):
    """Adaptive estimates at rest lie on a continuum of equilibria when Y theta_hat alone is
    determined (any D_hat when v = 0; K_hat q + D_hat v fixed when the observer reports a
    velocity bias): the neutral directions of the controller block. Take the point of the
    continuum nearest to the initial estimates theta_0, which is where the gradient law
    theta' = -gamma Y^T r, started at the set-point, moves theta (in the range of Y^T)."""
    xs = xs.copy()
    states = {b.name: xs[slices[b.name]] for b in blocks}
    inputs = _signals(blocks, system, states)
    for b in blocks:
        if b.kind != "AdaptivePassivityController" or not b.states:
            continue
        lin = central_linearize(b.system, states[b.name], inputs[b.name])
        N = neutral_basis(lin.A, lin.B)
        if not N.shape[1]:
            continue
        trial = xs.copy()
        theta = xs[slices[b.name]]
        trial[slices[b.name]] = theta + N @ (N.T @ (b.slave.controller.theta_0 - theta))
        new_residual = np.abs(closed._rhs(0.0, trial, np.zeros(0))).max()
        if new_residual <= max(10 * residual, 1e-9 * scale):
            xs = trial
    return xs


def _operating_point(closed, x_guess: np.ndarray, fixed: list[int], name: str):
    """(operating point, largest residual, residual scale) of ``closed`` near ``x_guess``,
    the states ``fixed`` (indices) held at their guessed values: Levenberg-Marquardt from the
    guess, else from where the loop's own dynamics (those states frozen) carry the guess in
    ``MARCH_S`` s (stiff BDF). Raises NoOperatingPoint naming ``name`` and both tries."""
    from scipy.integrate import solve_ivp

    kwargs = {}
    if fixed:
        held = set(fixed)
        kwargs = {"state_indices": fixed,
                  "deriv_indices": [i for i in range(x_guess.size) if i not in held]}
    no_inputs = np.zeros(0)
    scale = np.abs(closed._rhs(0.0, x_guess, no_inputs)).max() + 1.0

    def search(start: np.ndarray):
        op = control.find_operating_point(
            closed, start, [], return_result=True, root_method="lm",
            root_kwargs={"options": {"xtol": 1e-14, "ftol": 1e-14}}, **kwargs)
        xs = np.asarray(op.states, float)
        residual = np.abs(closed._rhs(0.0, xs, no_inputs)).max() \
            if np.all(np.isfinite(xs)) else math.inf
        return op, residual

    def loop_rate(t, x):
        rate = np.asarray(closed._rhs(t, x, no_inputs), float)
        rate[fixed] = 0.0
        return rate

    tries = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for start in ("the guess", f"the loop after {MARCH_S:g} s"):
            try:
                if start == "the guess":
                    x0 = x_guess
                else:
                    march = solve_ivp(loop_rate, (0.0, MARCH_S), x_guess, method="BDF",
                                      rtol=1e-6, atol=1e-9)
                    if march.status != 0:
                        tries.append(f"from {start}: the march stopped ({march.message})")
                        continue
                    x0 = march.y[:, -1]
                op, residual = search(x0)
            except (ValueError, PlantStateError) as exc:  # a trial state the model refuses
                tries.append(f"from {start}: a trial state outside the model's domain "
                             f"({exc})")
                continue
            if residual <= 1e-6 * scale:
                return op, residual, scale
            tries.append(f"from {start}: largest residual {residual:.3g}; "
                         f"{op.result.message}")
    raise NoOperatingPoint(f"{name}: no operating point found ({'; '.join(tries)})")


def analyse_system(system: SystemSpec, hysteresis: str = LOADING, h_star="path",
                   study: int | None = None, controller: str | None = None
                   ) -> StabilityAnalysis:
    """Linear analysis of a system whose trajectory holds a tip (see :func:`hold_at`).

    ``h_star``: the plant's hysteresis force at the operating point, N: "path" (reached by
    driving from the plant's q0 to the set-point, see module doc), "zero", or 3n numbers (one
    per actuator of an arm of n sections).
    """
    if hysteresis not in HYSTERESIS_MODES:
        raise ValueError(f"hysteresis = {hysteresis!r} must be one of {HYSTERESIS_MODES}")
    plant_comp = plant_component(system)
    # first pass: blocks without h, to find the set-point q_d
    trial = [make_block(c, FROZEN) for c in system.components]
    plant_trial = next(b for b in trial if b.name == plant_comp.name)
    N = plant_trial.actuators
    if not plant_trial.slave.model.params.hysteresis:
        h = None
        blocks = trial
    else:
        traj = next((b for b in trial if b.kind == "TrajectoryGenerator"), None)
        q_d = (np.asarray(traj.system.output(0.0, [], [])[:N]) if traj is not None
               else plant_trial.slave.q0)
        if isinstance(h_star, str):
            if h_star == "path":
                h = path_hysteresis(plant_trial.slave.q0, q_d,
                                    *bouc_wen_constants(plant_trial.slave.model))
            elif h_star == "zero":
                h = np.zeros(N)
            else:
                raise ValueError(f"h_star = {h_star!r} must be 'path', 'zero' or {N} numbers")
        else:
            h = np.asarray(h_star, float).ravel()
            if h.size != N:
                raise ValueError(f"h_star has {h.size} numbers: the plant has {N} actuators")
        blocks = [make_block(c, hysteresis, h) for c in system.components]
    syslist = [b.system for b in blocks]
    closed = control.interconnect(syslist, connections=pc_connections(system), inplist=[],
                                  outlist=[], check_unused=False,
                                  name=f"{system.name}_closed")
    # initial guess: each block's nominal state; the plant at the set-point
    guess, fixed, offset, slices = [], {}, 0, {}
    for b in blocks:
        x0 = np.array(b.x0, float)
        if b.name == plant_comp.name:
            traj = next((t for t in blocks if t.kind == "TrajectoryGenerator"), None)
            if traj is not None:
                x0[:N] = np.asarray(traj.system.output(0.0, [], []))[:N]
            x0[N:2 * N] = 0.0
        if b.kind == "HighGainObserver":
            x0[:] = 0.0  # filled below from the plant guess
        guess.append(x0)
        fixed.update({offset + i: v for i, v in b.fixed.items()})
        slices[b.name] = slice(offset, offset + x0.size)
        offset += x0.size
    x_guess = np.concatenate(guess) if guess else np.zeros(0)
    plant_x = x_guess[slices[plant_comp.name]]
    for b in blocks:
        if b.kind == "HighGainObserver":
            x_guess[slices[b.name]] = plant_x[:2 * N]
    ix = sorted(fixed)
    for i, v in fixed.items():
        x_guess[i] = v
    op, residual, scale = _operating_point(closed, x_guess, ix, system.name)
    xs = np.asarray(op.states, float)
    xs = _nearest_estimates(closed, blocks, system, xs, slices, residual, scale)
    op.states[:] = xs
    states = {b.name: xs[slices[b.name]] for b in blocks}
    inputs = _signals(blocks, system, states)
    linear = central_linearize(closed, xs, np.zeros(0))
    block_linear, neutral, reduced = {}, {}, {}
    for b in blocks:
        lin = central_linearize(b.system, states[b.name], inputs[b.name])
        block_linear[b.name] = lin
        N = neutral_basis(lin.A, lin.B)
        neutral[b.name] = N
        reduced[b.name] = reduce_block(lin, N)
    return StabilityAnalysis(system, blocks, closed, op, linear, block_linear, neutral,
                             reduced, states, inputs, hysteresis, h, study, controller)


@dataclass
class RestPoint:
    """The open-loop plant linearised at rest: the arm held at q by the static force tau.

    Attributes:
        block: the plant block (``linear_blocks.plant_block``: the FMU's slave class).
        x: the state (q, qd = 0 and, with Bouc-Wen states, h).
        tau: the actuator forces that hold the arm there (N): K q + G(q) + H.
        linear: the plant's linearisation there (central differences), inputs tau.
    """

    block: Block
    x: np.ndarray
    tau: np.ndarray
    linear: control.StateSpace

    @property
    def actuators(self) -> int:
        return self.block.actuators

    def poles(self) -> np.ndarray:
        """The open-loop eigenvalues (1/s), sorted by real part."""
        ev = np.linalg.eigvals(self.linear.A)
        return ev[np.argsort(ev.real, kind="stable")]

    def static_stiffness(self) -> np.ndarray:
        """K + dG/dq at the rest point (N/m), from the linearisation alone: the qd rows are
        qdd = M^-1 (dtau - (K + dG/dq) dq - ...), so B_qd = M^-1 and
        K + dG/dq = -B_qd^-1 A_qd,q (symmetric: dG/dq is the Hessian of the potential)."""
        N = self.actuators
        rows = slice(N, 2 * N)
        return -np.linalg.solve(self.linear.B[rows, :], self.linear.A[rows, :N])


def plant_at_rest(sections: int = 1, q=None, parameters: dict | None = None,
                  hysteresis: str = FROZEN) -> RestPoint:
    """The open-loop plant of ``sections`` (its FMU family's slave class) at rest at ``q``
    (m; default the plant's q0: the paper's start, scaled to the arm for n sections), held
    there by the static force: the plant with hysteresis off (``parameters`` override the
    plant's, e.g. ``{"hysteresis": True}``, then ``hysteresis`` chooses its model, h at its
    start value h0 = 0). MODEL.md: three default sections are statically unstable at the
    scaled start (two eigenvalues of K + dG/dq below 0, two open-loop poles above 0)."""
    from cosim.runtime.build import check_sections, family_name
    from cosim.runtime.system import ComponentSpec

    fmu = family_name(PLANT_MODEL, check_sections(sections))
    params = {"hysteresis": False, **(parameters or {})}
    probe = make_block(ComponentSpec("plant", fmu, params), hysteresis)
    N = probe.actuators
    if q is not None:
        params.update(dict(zip(vector("q0", N), np.asarray(q, float).reshape(N))))
        probe = make_block(ComponentSpec("plant", fmu, params), hysteresis)
    x = np.array(probe.x0, float)
    x[N:2 * N] = 0.0

    def qdd(tau):
        return np.asarray(probe.system.dynamics(0.0, x, tau), float)[N:2 * N]

    # qdd is affine in tau (M^-1 tau - M^-1 (K q + C qd + G + H)): solve qdd(tau) = 0
    zero = np.zeros(N)
    base = qdd(zero)
    Minv = np.column_stack([qdd(e) - base for e in np.eye(N)])
    tau = np.linalg.solve(Minv, -base)
    return RestPoint(probe, x, tau, central_linearize(probe.system, x, tau))


def analyse_ssp(path, tip=None, hysteresis: str = LOADING, h_star="path") -> StabilityAnalysis:
    """Analysis of the closed loop in an SSP file (``softarm export-ssp``), its connections
    and parameter bindings as read by ``cosim.runtime.ssp.read_system``."""
    from cosim.runtime.ssp import read_system

    system, _ = read_system(path)
    return analyse_system(hold_at(system, DEFAULT_TIP if tip is None else tip), hysteresis,
                          h_star)


def analyse(study: int, controller: str, tip=None, step: float = 1e-3,
            hysteresis: str = LOADING, h_star="path", sections: int = 1) -> StabilityAnalysis:
    """Analysis of ``controller`` in ``study`` for an arm of ``sections`` about the hold point
    ``tip`` (default: the paper's circle at t = 0, scaled to the arm); returns the
    python-control objects (see module doc)."""
    system = analysis_system(study, controller, tip, step, sections)
    return analyse_system(system, hysteresis, h_star, study, controller)


__all__ = ["analyse", "analyse_ssp", "analyse_system", "analysis_system", "hold_at",
           "StabilityAnalysis", "Margins", "channel_margins", "channel_loop", "MARGIN_OMEGA",
           "central_linearize", "neutral_basis", "reduce_block", "zoh", "jacobi_block",
           "pole_table", "finite", "pc_connections", "plant_component", "plant_input_connections",
           "ORDERINGS", "PLANT_MAPS", "ZOH", "INTEGRATOR", "DEFAULT_TIP", "FROZEN", "LOADING",
           "UNLOADING", "PLANT_MODEL", "advance_at_cap", "default_tip", "plant_actuators",
           "RestPoint", "plant_at_rest", "AnalysisError", "NoOperatingPoint", "MARCH_S"]
