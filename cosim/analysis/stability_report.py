"""Tables, plots and the command line of the stability analysis (``cosim.analysis.stability``).

    softarm stability --study N --controller C [--sections K] [--step H] [--out DIR] [--json]
        [--tip X Y Z] [--hysteresis loading|unloading|frozen] [--h-star path|zero|h1,h2,...]
        [--no-plots] [--fmu-check] [--observe] [--fmus DIR]

N and C may be ``all``. ``--sections K`` analyses the loop of an arm of K sections (the FMU
family ``<Name>_<K>s``: every signal 3K wide, the hold tip scaled to the arm; file names
``study<N>_<C>_<K>s...``). Prints the tables (operating point, poles with damping ratios and time
constants, loop-at-a-time margins, disk margin, sensitivity peak, sampled-data spectral radius
and largest stable step per ordering, and with plant hysteresis the comparison of the Bouc-Wen
treatments) and writes ``DIR/study<N>_<C>_{bode,nyquist,poles}.png`` and
``DIR/study<N>_<C>.json``.
``--json`` prints the JSON object instead of the tables (several pairs: ``{"results": [...]}``);
infinite margins are ``null``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from cosim import cliargs
from cosim.analysis.stability import (
    FROZEN,
    HYSTERESIS_MODES,
    LOADING,
    OMEGA,
    ORDERINGS,
    UNLOADING,
    AnalysisError,
    StabilityAnalysis,
    analyse,
    analyse_system,
    channel_loop,
    finite,
    pole_table,
)
from cosim.analysis.stability_checks import fmu_check, observed_max_step
from cosim.runtime.fmudir import fmu_folder, models
from cosim.runtime.master import FEEDTHROUGH, JACOBI
from cosim.runtime.outputs import check_folder
from cosim.studies import scenarios


def _fmt(x, spec=".3g", unit_scale=1.0):
    """A number for the tables; None (JSON's infinite) and inf print as "inf"."""
    if x is None or (isinstance(x, float) and math.isinf(x) and x > 0):
        return "inf"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return format(x * unit_scale, spec)


def text_report(a: StabilityAnalysis, summary: dict, hysteresis_rows=None) -> str:
    """The tables ``softarm stability`` prints."""
    lines = []
    arm = "" if a.sections == 1 else f", {a.sections} sections"
    title = (f"Study {a.study}, controller {a.controller}{arm}" if a.study is not None
             else a.system.name)
    tip = summary["hold_tip"]
    lines.append(f"{title}: hold tip {tip} m; {a.system.description}")
    for b in a.blocks:
        lines.append(f"  {b.name:<11} {b.fmu:<28} {b.notes}")
    lines.append("operating point: q* = " + np.array2string(a.q_star, precision=6)
                 + " m, tau* = " + np.array2string(a.tau_star, precision=3) + " N")
    sat = a.saturated_channels()
    if sat:
        lines.append(f"  saturated at the operating point (zero loop gain): {sat}")
    lines.append(f"closed-loop poles (continuous; {a.neutral_count} neutral = conserved "
                 "quantities, listed but excluded from the verdict): "
                 + ("stable" if summary["stable"] else "UNSTABLE"))
    lines.append(f"  {'pole (1/s)':>26} {'wn (rad/s)':>11} {'zeta':>7} {'tau (s)':>10}")
    poles = a.poles()
    tiny = 1e-9 * max(1.0, float(np.max(np.abs(poles)))) if poles.size else 0.0
    for p, wn, zeta, tc in pole_table(poles):
        if abs(p) < tiny:
            lines.append(f"  {'0 (neutral)':>26} {'-':>11} {'-':>7} {'-':>10}")
            continue
        ptxt = f"{p.real:.4g}" + (f" +/- {abs(p.imag):.4g}j" if abs(p.imag) > 0 else "")
        lines.append(f"  {ptxt:>26} {wn:>11.4g} {zeta:>7.3f} {_fmt(tc):>10}")
    lines.append("margins, loop broken at the plant input (loop-at-a-time, others closed):")
    lines.append(f"  {'channel':<8} {'GM':>8} {'GM dB':>7} {'low GM':>7} {'PM deg':>7} "
                 f"{'delay ms':>9} {'wc rad/s':>9}")
    for name, m in summary["margins"].items():
        lines.append(f"  {name:<8} {_fmt(m['gain_margin']):>8} {_fmt(m['gain_margin_db']):>7} "
                     f"{_fmt(m['lower_gain_margin']):>7} {_fmt(m['phase_margin_deg']):>7} "
                     f"{_fmt(m['delay_margin_s'], '.3g', 1e3):>9} "
                     f"{_fmt(m['crossover_rad_s']):>9}")
    by_frd = [name for name, m in summary["margins"].items() if m.get("method") == "frd"]
    if by_frd:
        lines.append(f"  ({', '.join(by_frd)}: crossings from the frequency response on a "
                     "grid, the polynomial method fails on this loop)")
    d = summary["disk_margin"]
    lines.append(f"  MIMO disk margin alpha = {d['alpha']:.3g} (gain +/- {_fmt(d['gain_db'])} dB,"
                 f" phase +/- {_fmt(d['phase_deg'])} deg); peak sigma_max(S) = "
                 f"{summary['sensitivity_peak']:.3g} at {summary['sensitivity_peak_rad_s']:.3g}"
                 " rad/s")
    lines.append(f"sampled data (ZOH, h = {summary['step_s'] * 1e3:g} ms):")
    lines.append(f"  {'ordering':<12} {'spectral radius':>16} {'max stable step':>16}")
    for o in ORDERINGS:
        hmax = summary["max_stable_step_s"][o]
        lines.append(f"  {o:<12} {summary['spectral_radius'][o]:>16.6f} "
                     f"{(_fmt(hmax, '.4g', 1e3) + ' ms') if hmax is not None else '> 200 ms':>16}")
    if hysteresis_rows:
        lines.append("hysteresis treatment (Bouc-Wen is not differentiable at qd = 0):")
        lines.append(f"  {'model':<10} {'min GM':>7} {'min PM':>7} {'delay ms':>9} "
                     f"{'disk':>6} {'|S|max':>7} {'hmax ft ms':>10} {'hmax jac ms':>11}")
        for r in hysteresis_rows:
            lines.append(f"  {r['model']:<10} {_fmt(r['gm']):>7} {_fmt(r['pm']):>7} "
                         f"{_fmt(r['delay'], '.3g', 1e3):>9} {r['disk']:>6.3f} "
                         f"{r['ms']:>7.3g} {_fmt(r['hmax_ft'], '.4g', 1e3):>10} "
                         f"{_fmt(r['hmax_jac'], '.4g', 1e3):>11}")
    return "\n".join(lines)


def margin_row(a: StabilityAnalysis, model: str) -> dict:
    """Worst-channel margins and step limits of one analysis (for comparison tables)."""
    ms = a.margins()
    peak, _ = a.sensitivity_peak()
    return {"model": model, "gm": min(m.gain_margin for m in ms),
            "pm": min(m.phase_margin_deg for m in ms),
            "delay": min(m.delay_margin_s for m in ms), "disk": a.disk_margin()["alpha"],
            "ms": peak, "hmax_ft": a.max_stable_step(FEEDTHROUGH),
            "hmax_jac": a.max_stable_step(JACOBI)}


def hysteresis_comparison(a: StabilityAnalysis) -> list[dict]:
    """Margins with the plant's Bouc-Wen linearised per branch and frozen (same h*)."""
    rows = []
    for mode in (LOADING, UNLOADING, FROZEN):
        b = a if mode == a.hysteresis else analyse_system(a.system, mode, a.h_star, a.study,
                                                          a.controller)
        rows.append(margin_row(b, mode))
    return rows


def _db(x) -> np.ndarray:
    """20 log10 |x|, NaN where x = 0 (a saturated channel has no loop gain)."""
    mag = np.abs(np.asarray(x))
    out = np.full(mag.shape, np.nan)
    out[mag > 0] = 20 * np.log10(mag[mag > 0])
    return out


def plots(a: StabilityAnalysis, out: Path, step: float, prefix: str) -> list[Path]:
    """Bode, Nyquist and pole maps as PNG (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    w = OMEGA
    L = a.loop
    loops = [channel_loop(L, i) for i in range(L.ninputs)]
    paths = []

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for i, Li in enumerate(loops):
        r = np.asarray(Li(1j * w)).reshape(-1)
        ax1.semilogx(w, _db(r), label=f"L{i + 1} (tau[{i + 1}], others closed)")
        ax2.semilogx(w, np.rad2deg(np.unwrap(np.angle(r))), label=f"L{i + 1}")
    resp = L(1j * w)
    smax = [np.linalg.svd(np.linalg.inv(np.eye(L.noutputs) + resp[:, :, k]),
                          compute_uv=False)[0]
            for k in range(w.size)]
    ax1.semilogx(w, _db(np.array(smax)), "k--", label="sigma_max(S), MIMO")
    ax1.axhline(0, color="grey", lw=0.5)
    ax1.set_ylabel("magnitude (dB)")
    ax1.legend(fontsize=8)
    ax1.set_title(f"{prefix}: loop broken at the plant input")
    ax2.axhline(-180, color="grey", lw=0.5)
    ax2.set_ylabel("phase (deg)")
    ax2.set_xlabel("omega (rad/s)")
    fig.tight_layout()
    paths.append(out / f"{prefix}_bode.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 6))
    for i, Li in enumerate(loops):
        r = np.asarray(Li(1j * w)).reshape(-1)
        line, = ax.plot(r.real, r.imag, label=f"L{i + 1}")
        ax.plot(r.real, -r.imag, "--", color=line.get_color(), lw=0.7)
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(-1 + np.cos(t), np.sin(t), color="grey", lw=0.5)
    ax.plot([-1], [0], "r+", ms=12)
    ax.set_xlim(-3, 3)
    ax.set_ylim(-3, 3)
    ax.set_aspect("equal")
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.legend(fontsize=8)
    ax.set_title(f"{prefix}: Nyquist (zoom; circle |1 + L| = 1)")
    fig.tight_layout()
    paths.append(out / f"{prefix}_nyquist.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5.5))
    p = a.poles()
    ax1.plot(p.real, p.imag, "kx", label="continuous closed loop")
    ax1.set_xscale("symlog", linthresh=1.0)
    ax1.axvline(0, color="grey", lw=0.5)
    ax1.set_xlabel("Re (1/s, symlog)")
    ax1.set_ylabel("Im (rad/s)")
    ax1.set_title(f"{prefix}: poles ({a.neutral_count} neutral at 0)")
    ax1.legend(fontsize=8)
    ax2.plot(np.cos(t), np.sin(t), color="grey", lw=0.5)
    for o, mk in zip(ORDERINGS, ("o", "x")):
        z = np.linalg.eigvals(a.discrete_loop(step, o).A)
        ax2.plot(z.real, z.imag, mk, mfc="none",
                 label=f"{o}: rho = {np.max(np.abs(z)):.4f}")
    ax2.set_aspect("equal")
    ax2.set_xlabel("Re z")
    ax2.set_ylabel("Im z")
    ax2.set_title(f"sampled, h = {step * 1e3:g} ms (neutral removed)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / f"{prefix}_poles.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


# ---------------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--study", required=True, help="study number 1-4, or 'all'")
    p.add_argument("--controller", required=True,
                   help="a registered controller (built in: kinematic, pdfl, pdfl_hc, passivity, "
                        "adaptive, adaptive_sigma), or 'all'"
                        " (the study's controllers)")
    cliargs.add_sections(p)
    p.add_argument("--step", type=cliargs.positive, default=1e-3,
                   help="communication step, s")
    p.add_argument("--out", default="out/stability", help="folder for the PNGs and JSON")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--tip", type=cliargs.finite, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="held tip position, m (default: the paper's circle at t = 0)")
    p.add_argument("--hysteresis", choices=HYSTERESIS_MODES, default=LOADING,
                   help="Bouc-Wen linearisation when the plant has hysteresis")
    p.add_argument("--h-star", default="path",
                   help="hysteresis force at the operating point: path, zero or h1,h2,... "
                        "(N, one per actuator: 3 per section)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    p.add_argument("--fmu-check", action="store_true",
                   help="also linearise the plant FMU by finite differences of one step")
    p.add_argument("--observe", action="store_true",
                   help="also find the real co-simulation's largest converging step")
    cliargs.add_fmus(p, "the loop's FMUs (for --fmu-check/--observe)")


def _pairs(study: str, controller: str) -> list[tuple[int, str]]:
    try:
        numbers = sorted(scenarios.STUDIES) if study == "all" else [int(study)]
    except ValueError:
        raise ValueError(f"--study {study!r} must be 1-4 or 'all'") from None
    pairs = []
    for n in numbers:
        s = scenarios.study(n)
        if controller == "all":
            pairs += [(n, c) for c in s.controllers]
        elif controller in scenarios.study_controllers(s) or study != "all":
            pairs.append((n, controller))
    if not pairs:
        raise ValueError(f"no study has the controller {controller!r}")
    return pairs


def _write_summary(out: Path, prefix: str, summary: dict) -> dict:
    """``summary`` as ``out/<prefix>.json`` (a loop's analysis, or why it has none)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{prefix}.json").write_text(json.dumps(summary, indent=1))
    return summary


def run(args) -> int:
    try:
        pairs = _pairs(args.study, args.controller)
        sections = args.sections
        h_star = args.h_star
        if h_star not in ("path", "zero"):
            h_star = [cliargs.finite(v) for v in h_star.split(",")]
            if len(h_star) != 3 * sections:
                raise ValueError(f"--h-star {args.h_star!r}: give path, zero or "
                                 f"{3 * sections} forces h1,h2,... (one per actuator)")
        # ValueError names the choices
        systems = [scenarios.system(n, c, sections=sections) for n, c in pairs]
        for system in systems:
            for line in scenarios.unconnected_inputs(system):
                print(f"warning: {line}", file=sys.stderr)
        if args.fmus is not None or args.fmu_check or args.observe:  # before any analysis
            fmu_folder(args.fmus, models(*systems), quiet=args.quiet, sections=(sections,))
        out = check_folder(args.out)
    except argparse.ArgumentTypeError as exc:
        print(f"error: --h-star {args.h_star!r}: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    results, failed = [], []
    for n, c in pairs:
        prefix = f"study{n}_{c}" + ("" if sections == 1 else f"_{sections}s")
        try:
            a = analyse(n, c, tip=args.tip, step=args.step, hysteresis=args.hysteresis,
                        h_star=h_star, sections=sections)
        except AnalysisError as exc:  # this loop has no analysis; the others go on
            print(f"error: study {n}, {c}: {exc}", file=sys.stderr)
            results.append(_write_summary(out, prefix, {
                "study": n, "controller": c, "sections": sections, "error": str(exc)}))
            failed.append(prefix)
            continue
        summary = a.summary(args.step)
        rows = None
        if a.h_star is not None:
            rows = hysteresis_comparison(a)
            summary["hysteresis_comparison"] = [
                {k: (finite(v) if isinstance(v, float) else v) for k, v in r.items()}
                for r in rows]
        if args.fmu_check or args.observe:
            fmu_dir = fmu_folder(args.fmus, models(a.system), quiet=args.quiet,
                                 sections=(sections,))
        if args.fmu_check:
            checks = {}
            for label, ms in (("default", None), ("max_step_h/16", args.step / 16)):
                r = fmu_check(a, args.step, fmu_dir, max_step=ms)
                checks[label] = {"relative_difference": r["relative_difference"],
                                 "max_eig_difference": r["max_eig_difference"]}
            summary["fmu_check"] = checks
        if args.observe:
            observed = {}
            for o in ORDERINGS:
                hp = a.max_stable_step(o)
                if hp in (0.0, math.inf):
                    observed[o] = None
                    continue
                observed[o] = finite(observed_max_step(a, o, fmu_dir, 0.7 * hp, 1.4 * hp))
            summary["observed_max_step_s"] = observed
        if not args.no_plots:
            summary["plots"] = [str(p) for p in plots(a, out, args.step, prefix)]
        results.append(_write_summary(out, prefix, summary))
        if not args.json:
            print(text_report(a, summary, rows))
            if "fmu_check" in summary:
                print("FMU check (plant one-step map, FMU finite differences vs model ZOH):",
                      json.dumps(summary["fmu_check"]))
            if "observed_max_step_s" in summary:
                print("observed max stable step (real co-simulation):",
                      json.dumps(summary["observed_max_step_s"]))
            print()
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else {"results": results}))
    if failed:
        print(f"error: {len(failed)} of {len(pairs)} loops not analysed ({', '.join(failed)}); "
              f"their JSON files hold the reason", file=sys.stderr)
        return 1
    return 0


__all__ = ["text_report", "margin_row", "hysteresis_comparison", "plots", "add_arguments",
           "run"]
