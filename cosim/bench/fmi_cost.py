"""Co-simulation benchmarks: study 4's heaviest loop against its floor and its peers.

    study4_wall_s            the loop (adaptive + sigma modification, observer, sensor; 10 s
                             simulated, 1 ms step) through the FMUs and the fmpy master,
                             instantiation and initialization included
    study4_rtf               simulated time / study4_wall_s
    study4_loop_s            the stepping loop alone (no instantiation)
    study4_inprocess_wall_s  the same FMU classes called directly, in the master's order
                             (``DirectLoop``), without FMI: its stepping loop
    study4_us_per_step       the stepping loop per 1 ms step, wall; study4_cpu_us_per_step
                             the same in the thread's CPU time, study4_cpu_rtf its rtf
    floor_us_per_step        the same system made of trivial pythonfmu FMUs answering the
                             per-step calls with pythonfmu's own Fmi2Slave code (same
                             variables and ModelStructure, no computation, no softarm base
                             class) through the same master, per step (wall; and
                             floor_cpu_us_per_step in thread CPU time): the unavoidable cost
                             of five pythonfmu FMUs
    cosim_over_floor         study4_cpu_us_per_step / floor_cpu_us_per_step
    yardstick_us_per_step    the whole loop compiled in process by numba from the FMUs' own
                             kernels (``cosim.bench.yardstick``), per step, thread CPU time;
                             cosim_over_yardstick = study4_cpu_us_per_step / it
    null_floor_cpu_us_per_step  the same stand-ins answering with nothing (a constant list of
                             outputs, inputs and steps ignored): pythonfmu's bridge and fmpy
                             alone, the least any pythonfmu FMU costs; plus the yardstick (the
                             physics), the least the loop can cost through pythonfmu
    startup_warm_s           a new process that imports the master, instantiates and
                             initialises study 4's five FMUs and makes one step: wall time
                             from the imports to the end of that step, with the caches warm
                             (the median of three launches after one that fills them);
                             startup_process_s the same process from exec to exit
                             (interpreter start and teardown included)
    load_average_before/after  the machine's 1-min load average around these runs
    fmi_floor_us_per_step    the same system made of trivial FMUs on the project's base
                             class (same variables; each output vector depends on whole
                             input vectors where the real one depends on any of their
                             elements, so the master's plan is the same; no computation)
    fmi_tax_ratio            (study4_loop - inprocess) / (floor x steps), stepping loops
                             only: 1.0 means the master adds nothing to what the FMI interface
                             itself costs
    floor_plant_calls_us     one step's FMI calls (setReal 3 inputs, doStep, getReal 12
                             outputs) on the plant's trivial stand-in, through fmpy
    bare_pythonfmu_calls_us  the same calls on a do-nothing FMU built on pythonfmu's own
                             Fmi2Slave (no softarm base class, no status shim): the two
                             agree when the floor is pythonfmu's bridge, not this project
    bare_c_calls_us          the same calls on a do-nothing C FMU (``bare_fmu.c``): what fmpy
                             and ctypes cost without a Python bridge behind the FMU
    solve_ivp_ratio          the monolithic peer (plant + observer integrated by
                             scipy.integrate.solve_ivp between 1 ms samples, at a tolerance
                             whose tip error against a tight reference is at most the
                             co-simulation's) wall time / the co-simulation's stepping loop,
                             over the same horizon (default 1 s: the peer is slow)
    peak_rss_mb              peak resident memory of ``softarm study 4`` for that loop, in
                             a child process
Each is the median over ``repeats`` runs (the ratios' two sides timed in the same rounds).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
from fmpy.fmi2 import fmi2Real, fmi2True, fmi2ValueReference

from cosim.bench.suite import median_us
from cosim.runtime.build import build_all, c_compiler, compile_library, linux64, slave_class
from cosim.runtime.fmu import FmuInstance, load_description
from cosim.runtime.master import FEEDTHROUGH, Master, exchange_plan, real_interface
from cosim.runtime.system import ComponentSpec, SystemSpec
from cosim.studies import scenarios

HEAVIEST = (4, "adaptive_sigma")


# -- the same classes without FMI ------------------------------------------------------
def in_process_slave(comp: ComponentSpec, fmu_path: Path):
    """(the FMU's class instantiated in process with the component's parameter values, its
    value references by name, its model description)."""
    md, _ = load_description(fmu_path)
    slave = slave_class(md.coSimulation.modelIdentifier)(instance_name=comp.name)
    refs = {v.name: v.valueReference for v in md.modelVariables}
    kinds = {v.name: v.type for v in md.modelVariables}
    for name, value in comp.parameters.items():
        setter = {"Real": slave.set_real, "Integer": slave.set_integer,
                  "Boolean": slave.set_boolean}[kinds[name]]
        setter([refs[name]], [value])
    return slave, refs, md


class DirectLoop:
    """The feedthrough-ordered master's exchange and stepping, calling the slaves directly.

    It follows the master's own plan (``exchange_plan``) and makes the same get/set/step
    calls as :class:`cosim.runtime.master.Master` with ordering "feedthrough", so its results are
    the co-simulation's, bit for bit (tested), minus the FMI layer.
    """

    def __init__(self, system: SystemSpec, fmu_dir: Path) -> None:
        self.system = system
        self.slaves, self.outputs, depends = {}, {}, {}
        for comp in system.components:
            slave, refs, md = in_process_slave(comp, system.fmu_path(comp, fmu_dir))
            self.outputs[comp.name], depends[comp.name] = real_interface(md)
            self.slaves[comp.name] = (slave, refs)
        self.order, self.feedthrough, self.rewrite = exchange_plan(system, depends)
        self.inputs = {c.name: [] for c in system.components}
        for con in system.connections:
            self.inputs[con.target].append(con)
        self.cache = {n: [0.0] * len(self.outputs[n]) for n in self.slaves}
        self.out_refs = {n: [self.slaves[n][1][o] for o in self.outputs[n]] for n in self.slaves}
        self.in_refs = {n: [self.slaves[n][1][c.input] for c in self.inputs[n]]
                        for n in self.slaves}
        self.in_src = {n: [(c.source, self.outputs[c.source].index(c.output))
                           for c in self.inputs[n]] for n in self.slaves}

    def _write(self, name):
        if self.in_refs[name]:
            values = [self.cache[s][i] for s, i in self.in_src[name]]
            self.slaves[name][0].set_real(self.in_refs[name], values)

    def _read(self, name):
        if self.out_refs[name]:
            self.cache[name] = self.slaves[name][0].get_real(self.out_refs[name])

    def _exchange(self):
        for n in self.order:
            if self.feedthrough[n]:
                self._write(n)
            self._read(n)
        for n, reread in self.rewrite:
            self._write(n)
            if reread:
                self._read(n)

    def run(self, stop: float, step: float) -> np.ndarray:
        """Rows (time, every output) like the master's; ``loop_time`` (s) is kept."""
        for slave, _ in self.slaves.values():
            slave.setup_experiment(0.0, stop)
            slave.enter_initialization_mode()
        self._exchange()
        for slave, _ in self.slaves.values():
            slave.exit_initialization_mode()
        steps = int(round(stop / step))
        rows = []
        names = [c.name for c in self.system.components]
        start = time.perf_counter()
        for k in range(steps + 1):
            t = k * step
            self._exchange()
            rows.append([t] + [v for n in names for v in self.cache[n]])
            if k == steps:
                break
            for n in names:
                if not self.slaves[n][0].do_step(t, step):
                    raise RuntimeError(f"{n} rejected the step at t = {t}")
        self.loop_time = time.perf_counter() - start
        return np.array(rows)


# -- the FMI floor ---------------------------------------------------------------------
_FLOOR_SCRIPT = '''"""Trivial stand-in for {model}: same interface, no computation."""

import numpy as np
from pythonfmu import Fmi2Slave

from softarm.fmi import BlockSlave


class {cls}(BlockSlave):
    """Benchmark floor: the FMI interface cost of {model} with nothing behind it."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
{declarations}

    def step(self, t, h):
        pass
{entry_points}'''

# The null floor answers them with nothing at all: a constant list of outputs, inputs and steps
# ignored. What remains is pythonfmu's C++ bridge and fmpy's ctypes calls, the part of a step no
# Python code inside the FMU can remove.
_NULL_ENTRY_POINTS = '''
    def get_real(self, vrs):
        return [0.0] * len(vrs)

    def set_real(self, vrs, values):
        pass

    def do_step(self, current_time, step_size):
        return True
'''

# The stock floor keeps the declarations (and so the modelDescription, whose ModelStructure the
# master's ordering needs) but answers the per-step calls with pythonfmu's own Fmi2Slave code:
# the cost of a pythonfmu FMU as such, without the project's base class and its checks.
_STOCK_ENTRY_POINTS = '''
    get_real = Fmi2Slave.get_real
    set_real = Fmi2Slave.set_real

    def do_step(self, current_time, step_size):
        return True
'''

#: the per-step entry points of each kind of floor (see floor_system)
_FLOOR_KINDS = {"base": "", "stock": _STOCK_ENTRY_POINTS, "null": _NULL_ENTRY_POINTS}


def _vectors(names: list[str]) -> dict[str, int]:
    sizes: dict[str, int] = {}
    for n in names:
        base = n.partition("[")[0]
        sizes[base] = sizes.get(base, 0) + 1
    return sizes


def floor_script(fmu_path: Path, cls: str, kind: str = "base") -> str:
    """A trivial FMU script with the interface of ``fmu_path``, its per-step FMI calls
    answered by the project's base class (``kind="base"``), by pythonfmu's own Fmi2Slave
    (``"stock"``) or by nothing (``"null"``), see :func:`floor_system`."""
    md, _ = load_description(fmu_path)
    ins = [v.name for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
    lines = [f'        self.input("{b}", np.zeros({n}), "1", "input")'
             for b, n in _vectors(ins).items()]
    deps: dict[str, set[str]] = {}
    for u in md.outputs:
        base = u.variable.name.partition("[")[0]
        deps.setdefault(base, set()).update(d.name.partition("[")[0] for d in u.dependencies)
    outs = [u.variable.name for u in md.outputs]
    for base, n in _vectors(outs).items():
        spec = sorted(deps[base])
        lines.append(f'        self.output("{base}", np.zeros({n}), "1", "output", '
                     f'depends_on={spec if spec else None})')
    return _FLOOR_SCRIPT.format(model=md.modelName, cls=cls, declarations="\n".join(lines),
                                entry_points=_FLOOR_KINDS[kind])


def floor_system(system: SystemSpec, fmu_dir: Path, out_dir: Path,
                 kind: str = "base") -> SystemSpec:
    """The system with every component replaced by a trivial stand-in (built here) with the
    same variables and ModelStructure, doing no computation. Its per-step calls are answered
    by the project's base class (``kind="base"``: ``fmi_floor_us_per_step``), by pythonfmu's
    own Fmi2Slave code (``"stock"``: ``floor_us_per_step``, the cost of five pythonfmu FMUs),
    or by nothing at all (``"null"``: what pythonfmu's bridge and fmpy cost by themselves)."""
    if kind not in _FLOOR_KINDS:
        raise ValueError(f"floor kind {kind!r}: one of {', '.join(_FLOOR_KINDS)}")
    scripts = out_dir / f"{kind}_floor_scripts"
    scripts.mkdir(parents=True, exist_ok=True)
    components = []
    for comp in system.components:
        md, _ = load_description(system.fmu_path(comp, fmu_dir))
        model = md.coSimulation.modelIdentifier
        cls = f"{kind.capitalize()}Floor{model}"
        if not (scripts / f"{cls}.py").exists():
            (scripts / f"{cls}.py").write_text(floor_script(system.fmu_path(comp, fmu_dir), cls,
                                                            kind))
        components.append(ComponentSpec(comp.name, str(out_dir / f"{cls}.fmu")))
    build_all(out_dir, script_dir=scripts, verbose=False)
    return SystemSpec(f"floor_{system.name}", components, system.connections,
                      stop_time=system.stop_time, step=system.step)


_BARE_SCRIPT = '''"""pythonfmu's own base class with the plant's interface, doing nothing."""

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real


class BarePlant(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for i in range(3):
            setattr(self, f"u{i}", 0.0)
            self.register_variable(Real(f"u{i}", causality=Fmi2Causality.input))
        for i in range(12):
            setattr(self, f"y{i}", 0.0)
            self.register_variable(Real(f"y{i}", causality=Fmi2Causality.output,
                                        initial=Fmi2Initial.exact))

    def do_step(self, current_time, step_size):
        return True
'''


def pythonfmu_safe_extraction(fmu_path: Path) -> Path:
    """``fmu_path`` extracted where a *stock* pythonfmu FMU (no status shim) can run: it
    decodes only %20 of its resource URI and crashes the host on any other escape (a '+' or
    a non-ASCII letter in the path), so the folder goes under /tmp when the temporary folder's
    path has such characters. The project's FMUs need no such care (their shim decodes)."""
    root = tempfile.gettempdir()
    if not re.fullmatch(r"[A-Za-z0-9/_.\- ]+", root) and os.access("/tmp", os.W_OK):
        root = "/tmp"
    folder = Path(tempfile.mkdtemp(prefix="stock_pythonfmu_", dir=root))
    with zipfile.ZipFile(fmu_path) as archive:
        archive.extractall(folder)
    return folder


def exchange_call_us(fmu_path: Path, calls: int = 5000, repeats: int = 5,
                     stock_pythonfmu: bool = False) -> float:
    """One master step's FMI calls on one FMU through fmpy (setReal of its inputs, doStep,
    getReal of its outputs), us, median over ``repeats``. ``stock_pythonfmu``: the FMU has
    no status shim (see :func:`pythonfmu_safe_extraction`)."""
    if stock_pythonfmu:
        folder = pythonfmu_safe_extraction(fmu_path)
        try:
            return exchange_call_us(folder, calls, repeats)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
    inst = FmuInstance(fmu_path, "calls", logging=False)
    fmu = inst.fmu
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    variables = inst.description.modelVariables
    ins = [v.name for v in variables if v.causality == "input"]
    outs = [v.name for v in variables if v.causality == "output"]
    in_refs = (fmi2ValueReference * len(ins))(*inst.refs(ins))
    in_values = (fmi2Real * len(ins))()
    out_refs = (fmi2ValueReference * len(outs))(*inst.refs(outs))
    out_values = (fmi2Real * len(outs))()
    component = fmu.component
    clock = [0.0]  # each doStep starts where the last ended (the FMI calling sequence)

    def exchange():
        fmu.fmi2SetReal(component, in_refs, len(ins), in_values)
        fmu.fmi2DoStep(component, clock[0], 1e-3, fmi2True)
        clock[0] += 1e-3
        fmu.fmi2GetReal(component, out_refs, len(outs), out_values)

    us = median_us(exchange, calls, repeats)
    inst.close()
    return us


def bare_pythonfmu_fmu(out_dir: Path) -> Path:
    """A do-nothing FMU on pythonfmu's own Fmi2Slave (no softarm base class, no status
    shim) with the plant's interface: 3 inputs, 12 outputs."""
    from pythonfmu.builder import FmuBuilder

    script = out_dir / "BarePlant.py"
    script.write_text(_BARE_SCRIPT)
    return Path(FmuBuilder.build_FMU(script, dest=out_dir))


BARE_C_SOURCE = Path(__file__).with_name("bare_fmu.c")

_BARE_C_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="BareC" guid="{{softarm-bare-c}}"
  description="do-nothing C FMU with the plant's interface (benchmark)"
  variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="BareC" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
{variables}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{outputs}
    </Outputs>
    <InitialUnknowns>
{outputs}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def bare_c_fmu(out_dir: Path) -> Path | None:
    """``bare_fmu.c`` as an FMU (3 inputs, 12 outputs, no work), or None without a C
    compiler or off 64-bit Linux."""
    cc = c_compiler()
    if cc is None or not linux64():
        return None
    binary = compile_library(BARE_C_SOURCE, out_dir / "BareC.so", cc, ["-fvisibility=hidden"])
    variables = [f'    <ScalarVariable name="u{i}" valueReference="{i}" causality="input">'
                 '<Real start="0"/></ScalarVariable>' for i in range(3)]
    variables += [f'    <ScalarVariable name="y{i}" valueReference="{3 + i}" '
                  'causality="output"><Real/></ScalarVariable>' for i in range(12)]
    outputs = [f'      <Unknown index="{4 + i}" dependencies=""/>' for i in range(12)]
    fmu = out_dir / "BareC.fmu"
    with zipfile.ZipFile(fmu, "w") as archive:
        archive.writestr("modelDescription.xml", _BARE_C_DESCRIPTION.format(
            variables="\n".join(variables), outputs="\n".join(outputs)))
        archive.write(binary, "binaries/linux64/BareC.so")
    return fmu


# -- the monolithic peer ----------------------------------------------------------------
def solve_ivp_peer(stop: float, step: float, rtol: float, seed: int = 1):
    """Study 4's heaviest loop as one plain-Python program: plant and observer states
    integrated together by solve_ivp (Radau) between samples; the controller (and its
    adaptation, the sensor) sampled every ``step`` with zero-order hold. Returns tips."""
    from scipy.integrate import solve_ivp

    from softarm.controllers import SIGMA_TO_ZERO, AdaptivePassivityController
    from softarm.observer import HighGainObserver, gains_from_eps
    from softarm.parameters import ArmParameters
    from softarm.plant import SoftArmModel
    from softarm.sensor import NoisySensor
    from softarm.trajectory import TipPath

    s = scenarios.study(HEAVIEST[0])
    plant = SoftArmModel(ArmParameters(hysteresis=True))
    nominal = ArmParameters(K=scenarios.UNCERTAIN_K, D=scenarios.UNCERTAIN_D, hysteresis=False)
    g1, g2 = gains_from_eps(scenarios.OBSERVER_EPS)
    x = plant.initial_state()
    observer = HighGainObserver(nominal, g1=g1, g2=g2, q0=x[:3])
    controller = AdaptivePassivityController(model_params=nominal, gamma=s.sigma_gamma,
                                             sigma=s.sigma, sigma_mode=SIGMA_TO_ZERO)
    sensor = NoisySensor(s.noise_std, seed)
    path, p = TipPath(), plant.params
    z = np.concatenate([x, observer.state()])
    tips = [plant.tip(x)]
    for k in range(int(round(stop / step))):
        t = k * step
        ref = path.reference(t, p.L0, p.r)
        q_hat, qd_hat = z[9:12], z[12:15]
        tau = controller.force(ref, q_hat, qd_hat)
        controller.advance(ref, q_hat, qd_hat, step)
        y = sensor.measure(z[:3])
        sensor.advance()

        def rhs(_t, state, tau=tau, y=y):
            return np.concatenate([plant.derivative(state[:9], tau),
                                   observer.derivative(state[9:], y, tau)])

        z = solve_ivp(rhs, (t, t + step), z, method="Radau", rtol=rtol, atol=rtol * 1e-3).y[:, -1]
        tips.append(plant.tip(z[:9]))
    return np.array(tips)


_PEAK_RSS_KB = """
import resource
from pathlib import Path
try:  # this process's own peak: VmHWM is reset at exec, ru_maxrss is not (Linux keeps the
    # spawning parent's peak in it, which made the benchmark's own memory count here)
    status = Path("/proc/self/status").read_text()
    print(next(line.split()[1] for line in status.splitlines() if line.startswith("VmHWM")))
except (OSError, StopIteration):
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def peak_rss_mb(fmu_dir: Path, stop: float) -> float:
    """Peak RSS (MB) of a child process running the heaviest study-4 loop."""
    code = ("from cosim.studies.paper import run_one; "
            f"run_one({HEAVIEST[0]}, '{HEAVIEST[1]}', r'{fmu_dir}', 1e-3, {stop}, None)\n"
            + _PEAK_RSS_KB)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0


_STARTUP = """
import time
start = time.perf_counter()
from pathlib import Path
from cosim.runtime.master import Master
from cosim.studies import scenarios
system = scenarios.system({study}, {controller!r})
system.stop_time = system.step
Master(system, Path({fmu_dir!r}), progress=False, logging=False).run()
print(time.perf_counter() - start)
"""


def startup_s(fmu_dir: Path, launches: int = 3) -> tuple[float, float]:
    """(in the process, the whole process), wall s, medians of ``launches`` new processes
    that each import the master, instantiate and initialise study 4's five FMUs and make one
    step, after one more launch that fills the caches (e.g. numba's). The first figure runs
    from the imports to the end of that step; the second from exec to exit."""
    code = _STARTUP.format(study=HEAVIEST[0], controller=HEAVIEST[1],
                           fmu_dir=str(Path(fmu_dir).resolve()))
    inside, whole = [], []
    for launch in range(launches + 1):
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                              text=True)
        if launch:
            whole.append(time.perf_counter() - start)
            inside.append(float(done.stdout.strip().splitlines()[-1]))
    return float(np.median(inside)), float(np.median(whole))


def yardstick_us_per_step(stop: float, fmu_dir: Path) -> float | None:
    """Per-step thread CPU time (us) of the whole loop compiled in process
    (``cosim.bench.yardstick``), or None when numba is not importable."""
    try:
        from cosim.bench.yardstick import loop_us_per_step
    except ImportError:
        return None
    return loop_us_per_step(stop, fmu_dir)


def internal_steps(loop: DirectLoop, intervals: int) -> dict:
    """Accepted and rejected internal steps per communication step of the plant and the
    observer of a finished in-process run (the error-controlled integrator's work)."""
    figures = {}
    for name in ("plant", "observer"):
        if name not in loop.slaves:
            continue
        slave = loop.slaves[name][0]
        counter = getattr(slave, "observer", None) or slave  # the observer keeps its law's
        figures[f"study4_{name}_steps_per_interval"] = counter.steps_accepted / intervals
        figures[f"study4_{name}_rejected_per_interval"] = counter.steps_rejected / intervals
    return figures


def heaviest_system(step: float = 1e-3, stop: float = 10.0) -> SystemSpec:
    system = scenarios.system(*HEAVIEST, step=step)
    system.stop_time = stop
    return system


def bench_cosim(fmu_dir: Path, stop: float = 10.0, repeats: int = 3,
                peer_horizon: float = 1.0) -> dict:
    """The co-simulation figures (see module doc); medians over ``repeats`` runs."""
    system = heaviest_system(stop=stop)
    steps = int(round(stop / system.step))
    load_before = os.getloadavg()[0]
    walls, loops, cpus, direct_loops, floor_loops, stock, null = [], [], [], [], [], [], []
    with tempfile.TemporaryDirectory(prefix="floor_fmus_") as tmp:
        floor = floor_system(system, fmu_dir, Path(tmp))
        stock_floor = floor_system(system, fmu_dir, Path(tmp), kind="stock")
        null_floor = floor_system(system, fmu_dir, Path(tmp), kind="null")
        for _ in range(repeats):  # the setups interleaved, so that load hits them alike
            result = Master(system, fmu_dir, ordering=FEEDTHROUGH, progress=False,
                            logging=False).run()
            walls.append(result.wall_time)
            loops.append(result.loop_time)
            cpus.append(result.loop_cpu_time)
            direct = DirectLoop(system, fmu_dir)
            direct.run(stop, system.step)
            direct_loops.append(direct.loop_time)
            internal = internal_steps(direct, steps)
            floor_loops.append(Master(floor, fmu_dir, progress=False,
                                      logging=False).run().loop_time)
            bare = Master(stock_floor, fmu_dir, progress=False, logging=False).run()
            stock.append((bare.loop_time, bare.loop_cpu_time))
            null.append(Master(null_floor, fmu_dir, progress=False,
                               logging=False).run().loop_cpu_time)
        floor_plant = next(c.fmu for c in floor.components if "SoftArmPlant" in c.fmu)
        floor_plant_calls = exchange_call_us(Path(floor_plant))
        bare_calls = exchange_call_us(bare_pythonfmu_fmu(Path(tmp)), stock_pythonfmu=True)
        bare_c = bare_c_fmu(Path(tmp))
        bare_c_calls = exchange_call_us(bare_c) if bare_c else None
    wall, loop, cpu, direct_loop, floor_loop = (float(np.median(w)) for w in
                                                (walls, loops, cpus, direct_loops, floor_loops))
    floor_us = floor_loop / steps * 1e6
    stock_wall_us, stock_cpu_us = (float(np.median(v)) / steps * 1e6 for v in zip(*stock))
    cosim_cpu_us = cpu / steps * 1e6
    null_cpu_us = float(np.median(null)) / steps * 1e6
    yardstick_us = yardstick_us_per_step(stop, fmu_dir)
    # the peer on a shorter horizon, at matched accuracy against a tight reference
    short = heaviest_system(stop=peer_horizon)
    cosim = Master(short, fmu_dir, progress=False, logging=False).run()
    reference = solve_ivp_peer(peer_horizon, short.step, rtol=1e-10)
    cosim_error = np.abs(cosim.signal("plant", "tip", 3) - reference).max()
    peer_rtol, peer_walls, cosim_loops = None, [], [cosim.loop_time]
    for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        start = time.perf_counter()
        tips = solve_ivp_peer(peer_horizon, short.step, rtol=rtol)
        elapsed = time.perf_counter() - start
        if np.abs(tips - reference).max() <= cosim_error:
            peer_rtol, peer_walls = rtol, [elapsed]
            break
    # the ratio's two sides, side by side, median of ``repeats``
    for _ in range(repeats - 1 if peer_rtol else 0):
        cosim_loops.append(Master(short, fmu_dir, progress=False, logging=False).run().loop_time)
        start = time.perf_counter()
        solve_ivp_peer(peer_horizon, short.step, rtol=peer_rtol)
        peer_walls.append(time.perf_counter() - start)
    return {
        "study4_wall_s": wall,
        "study4_rtf": stop / wall,
        "study4_loop_s": loop,
        "study4_inprocess_wall_s": direct_loop,
        **internal,
        "study4_us_per_step": loop / steps * 1e6,
        "study4_cpu_us_per_step": cosim_cpu_us,
        "study4_cpu_rtf": stop / cpu,
        "floor_us_per_step": stock_wall_us,
        "floor_cpu_us_per_step": stock_cpu_us,
        "cosim_over_floor": cosim_cpu_us / stock_cpu_us,
        "null_floor_cpu_us_per_step": null_cpu_us,
        "yardstick_us_per_step": yardstick_us,
        "cosim_over_yardstick": (cosim_cpu_us / yardstick_us if yardstick_us else None),
        **dict(zip(("startup_warm_s", "startup_process_s"), startup_s(fmu_dir))),
        "fmi_floor_us_per_step": floor_us,
        "fmi_tax_ratio": (loop - direct_loop) / floor_loop,
        "floor_plant_calls_us": floor_plant_calls,
        "bare_pythonfmu_calls_us": bare_calls,
        "bare_c_calls_us": bare_c_calls,
        "solve_ivp_ratio": (float(np.median(peer_walls)) / float(np.median(cosim_loops))
                            if peer_walls else float("nan")),
        "solve_ivp_rtol": peer_rtol,
        "cosim_tip_error_vs_reference_m": float(cosim_error),
        "peak_rss_mb": float(np.median([peak_rss_mb(fmu_dir, stop) for _ in range(repeats)])),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg()[0],
    }


def scaling(fmu_dir: Path, steps=(1e-4, 5e-4, 1e-3, 2e-3, 5e-3),
            horizons=(1.0, 2.0, 5.0, 10.0)) -> dict:
    """Wall time of the heaviest loop against simulated time (1 ms) and against the step
    (1 s simulated, wall per simulated second)."""
    by_horizon = {}
    for T in horizons:
        by_horizon[T] = Master(heaviest_system(stop=T), fmu_dir, progress=False,
                               logging=False).run().wall_time
    by_step = {}
    for h in steps:
        by_step[h] = Master(heaviest_system(step=h, stop=1.0), fmu_dir, progress=False,
                            logging=False).run().wall_time
    return {"wall_s_by_simulated_s": by_horizon, "wall_s_per_simulated_s_by_step": by_step}


def plot_scaling(figures: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    T = sorted(figures["wall_s_by_simulated_s"])
    a.plot(T, [figures["wall_s_by_simulated_s"][t] for t in T], "o-")
    a.set_xlabel("simulated time (s)")
    a.set_ylabel("wall time (s)")
    a.set_title("study 4 adaptive+sigma, 1 ms step")
    a.grid(alpha=0.3)
    h = sorted(figures["wall_s_per_simulated_s_by_step"])
    b.loglog([1e3 * x for x in h], [figures["wall_s_per_simulated_s_by_step"][x] for x in h],
             "o-")
    b.set_xlabel("communication step (ms)")
    b.set_ylabel("wall time per simulated second (s)")
    b.set_title("cost against the step")
    b.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
