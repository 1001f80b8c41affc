"""Closed-loop identification of the plant through the firmware, over CAN, from the trace alone.

The experiment (:class:`Experiment`): a low-gain position loop in the
firmware holds the rod at ``position_m`` (by default P-only, 20 V/m, through
the PID law) while the host sends an excitation ``r`` in EXCITATION frames
that the firmware adds to its command ``u`` (the actuator integrates, so an
open-loop sweep would drive the rod into a stop).  The signal is periodic:

- ``sweep``: a logarithmic sine sweep over [f_lo, f_hi] Hz of one period
  (scipy.signal.chirp), repeated; the first period is discarded as the
  transient, the others are kept;
- ``multisine``: log-spaced lines of the period's frequency grid in the band,
  random phases; ``periods`` realisations, each played twice and its second
  playing kept (new phases each time, so the nonlinear distortions average
  out and show up in the coherence instead of in the estimate).

The estimate uses only the trace: ``r`` (EXCITATION), ``u`` (VALVE_COMMAND),
``y`` (PLANT_FEEDBACK), cut into the kept periods and averaged with Welch's
method (scipy.signal csd/welch, one segment per period, no window: the
signals are periodic in it):

- the indirect closed-loop estimate ``G = S_ry / S_ru`` (``r`` is external,
  so feedback and measurement noise do not bias it);
- the direct H1 estimate ``S_uy / S_uu`` beside it (biased in closed loop);
- coherences ``r -> y`` and ``r -> u``; a bin below ``coherence_min`` in
  either is marked poor and left out of the fits.

The fits (scipy.optimize.least_squares on the complex log of the ratio,
weighted by the coherence) compare the zero-order-hold discretisation of
each model at 10 ms with the sampled estimate: an integrator with a first-
order lag ``K / (s (tau s + 1))``, the form of the paper's eq. 53
``K / (tau s + 1)``, and an integrator with a resonance
``K wn^2 / (s (s^2 + 2 zeta wn s + wn^2))`` (the gas spring).  For the bench's
plant, its own small-signal response (:func:`sim_bridge.characterize.
frequency_response`, a sine per frequency at the same amplitude, at the
position and mean chamber pressure the trace shows) is computed beside it,
times the 10 ms hold's response.  Loop margins of the firmware's linear
laws on the fitted model and on the measured response come from
python-control (``control.frd``, ``stability_margins``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, TypedDict, cast

import numpy as np

import dbc
from dbc import PERIOD_S
from dbc.codec import codec
from dbc.enums import NodeState
from firmware_model.params import Params
from host.analysis.figures import plot_bode
from host.analysis.identify_types import (
    ComplexResponse,
    EstimateJson,
    FitQuality,
    IdentifyReport,
    IdentifyRun,
    MarginRow,
    ModelFit,
    PlantResponse,
    Truth,
)
from host.analysis.metrics import tick_origin
from host.analysis.trace import Record
from host.base.errors import UsageError
from host.base.jsonfile import write_json
from host.base.outdir import writes_into
from host.bench import engines
from host.bench.lockstep import BenchOptions
from host.design.experiment import DEFAULT_GAINS, FS_HZ, KINDS, Experiment, Setup
from host.design.ilc import PAPER_DEN, PAPER_MODEL, PAPER_NUM, zoh_response
from host.design.laws_tf import LINEAR_LAWS, law_tf
from host.scenarios.scenario import Scenario, initial_params, parse, plant_params
from sim_bridge.characterize import frequency_response, operating_point
from sim_bridge.plant import Plant
from sim_bridge.testplant import LinearPlant, NoisyPosition

__all__ = ["DEFAULT_GAINS", "KINDS", "Experiment", "Setup", "identify"]

FORMAT = "pneubench-identify"
LOG_LO, LOG_HI = math.log(1e-9), math.log(1e6)
"""Bounds of every fitted parameter (they are fitted as logarithms: all positive)."""
MAX_WEIGHT = 30.0
"""Cap on a bin's fit weight sqrt(coh / (1 - coh))."""
SWEEP_BANDS = 48
"""A sweep's bins are summed in this many log-spaced bands (cross spectra before the ratio)."""
COMPARE_POINTS = 8
"""Frequencies at which the bench plant's own sine response is computed."""

Progress = Callable[[str, float], None]


class Estimate(TypedDict):
    """The frequency responses of one amplitude's kept periods (numpy arrays, per point)."""

    frequency_hz: np.ndarray
    omega_rad_s: np.ndarray
    bins_per_point: list[int]
    g: np.ndarray
    h1: np.ndarray
    coherence_ry: np.ndarray
    coherence_ru: np.ndarray
    good: np.ndarray
    segments: int


def excitation(exp: Experiment) -> tuple[np.ndarray, list[bool], np.ndarray | None]:
    """The signal per tick of the experiment (V, rounded to the frame's mV), which periods
    are kept, and for a multisine the excited bins of a period."""
    from scipy import signal

    n = exp.n_period
    t = np.arange(n) * PERIOD_S
    if exp.kind == "sweep":
        one = exp.amplitude_v * signal.chirp(
            t, exp.f_lo_hz, n * PERIOD_S, exp.f_hi_hz, method="logarithmic", phi=-90
        )
        x = np.tile(one, exp.periods + 1)
        keep = [False] + [True] * exp.periods
        lines = None
    else:
        df = 1.0 / (n * PERIOD_S)
        lines = np.unique(np.round(np.geomspace(exp.f_lo_hz / df, exp.f_hi_hz / df, 60)))
        lines = lines.astype(int)
        rng = np.random.default_rng(exp.seed)
        parts = []
        k = np.arange(n)
        for _ in range(exp.periods):
            phases = rng.uniform(0, 2 * np.pi, len(lines))
            one = np.cos(2 * np.pi * np.outer(k, lines) / n + phases).sum(axis=1)
            parts += [exp.amplitude_v * one / np.abs(one).max()] * 2
        x = np.concatenate(parts)
        keep = [False, True] * exp.periods
    return np.round(x * 1000) / 1000, keep, lines


def scenario(
    exp: Experiment, controller: str, gains: dict[str, float], plant: Mapping[str, object]
) -> Scenario:
    """The bench scenario of the experiment: hold ``position_m``, 10 kg, chambers at the
    operating point Fig. 9 starts from (plant overrides after)."""

    base = plant_params(plant)
    start = operating_point(base, exp.position_m)
    n_total = exp.k_start + exp.n_period * len(excitation(exp)[1]) + round(0.5 / PERIOD_S)
    return parse(
        {
            "name": "identify",
            "description": f"closed-loop identification, {exp.kind} {exp.amplitude_v:g} V",
            "controller": controller,
            "duration_s": n_total * PERIOD_S,
            "reference": [{"hold": exp.position_m, "for_s": n_total * PERIOD_S}],
            "payload": [[0.0, base.payload_kg]],
            "plant": {
                **plant,
                "initial_position_m": start.initial_position_m,
                "initial_p_a_pa": start.initial_p_a_pa,
                "initial_p_b_pa": start.initial_p_b_pa,
            },
            "gains": gains,
        },
        source="identify",
    )


def excitation_per_tick(exp: Experiment, n_ticks: int) -> np.ndarray:
    """The voltage to send at each tick of the run (NaN outside the experiment)."""
    x, _, _ = excitation(exp)
    out = np.full(n_ticks, np.nan)
    out[exp.k_start : exp.k_start + len(x)] = x
    return out


# ------------------------------------------------------------------ trace -> data
def measured(records: list[Record]) -> dict[str, np.ndarray]:
    """Per-tick signals of an identification trace (NaN or -1 where a tick had no frame)."""

    t0 = tick_origin(records)
    n = max(round((r.t_s - t0) / PERIOD_S) for r in records) + 1
    out = {
        k: np.full(n, np.nan) for k in ("r", "u", "applied", "y", "contact", "pa", "pb", "state")
    }
    ids = {
        dbc.EXCITATION_ID: ("r", "ExcitationVoltage"),
        dbc.VALVE_COMMAND_ID: ("u", "ValveVoltage"),
        dbc.PLANT_FEEDBACK_ID: ("y", "RodPosition"),
        dbc.CONTROLLER_STATUS_ID: ("state", "NodeState"),
    }
    codecs = {i: codec(i) for i in ids}
    for rec in records:
        if rec.can_id not in ids or len(rec.data) != codecs[rec.can_id].length:
            continue
        k = round((rec.t_s - t0) / PERIOD_S)
        sig = codecs[rec.can_id].decode(rec.data)
        key, name = ids[rec.can_id]
        out[key][k] = sig[name]
        if rec.can_id == dbc.VALVE_COMMAND_ID:
            out["applied"][k] = sig["ExcitationApplied"]
        elif rec.can_id == dbc.PLANT_FEEDBACK_ID:
            out["contact"][k] = sig["HardStopContact"]
            out["pa"][k] = sig["PressureA"]
            out["pb"][k] = sig["PressureB"]
    return out


def health(data: dict[str, np.ndarray], exp: Experiment) -> list[str]:
    """What makes the experiment's data unusable, in words (empty: clean)."""
    x, keep, _ = excitation(exp)
    window = slice(exp.k_start, exp.k_start + len(x))
    problems = []
    for key, what in (("r", "EXCITATION"), ("u", "VALVE_COMMAND"), ("y", "PLANT_FEEDBACK")):
        missing = int(np.isnan(data[key][window]).sum())
        if missing:
            problems.append(f"{missing} ticks without {what}")
    not_applied = int(np.sum(data["applied"][window] != 1))
    if not_applied:
        problems.append(f"the firmware did not apply the excitation in {not_applied} ticks")
    states = data["state"][window]
    if np.any(states == int(NodeState.SAFE)) or np.any(states == int(NodeState.FAULT)):
        problems.append("the firmware entered SAFE or FAULT")
    elif np.any((states != int(NodeState.RUN)) & ~np.isnan(states)):
        problems.append("the firmware left RUN")
    contacts = int(np.nansum(data["contact"][window]))
    if contacts:
        problems.append(f"the rod touched a hard stop in {contacts} ticks (lower the amplitude)")
    return problems


def kept(data: dict[str, np.ndarray], exp: Experiment, key: str) -> np.ndarray:
    """The kept periods of one signal, concatenated."""
    _, keep, _ = excitation(exp)
    n = exp.n_period
    parts = [
        data[key][exp.k_start + j * n : exp.k_start + (j + 1) * n] for j, k in enumerate(keep) if k
    ]
    return np.concatenate(parts)


def estimate(data: dict[str, np.ndarray], exp: Experiment, coherence_min: float) -> Estimate:
    """Indirect and H1 frequency responses, coherences, good-bin flags (the band's bins,
    or a multisine's lines)."""
    from scipy import signal

    r, u, y = (np.nan_to_num(kept(data, exp, k)) for k in ("r", "u", "y"))
    kw = {"fs": FS_HZ, "window": "boxcar", "nperseg": exp.n_period, "noverlap": 0}
    f, s_ry = signal.csd(r, y, detrend="constant", **kw)
    _, s_ru = signal.csd(r, u, detrend="constant", **kw)
    _, s_uy = signal.csd(u, y, detrend="constant", **kw)
    _, s_rr = signal.welch(r, detrend="constant", **kw)
    _, s_uu = signal.welch(u, detrend="constant", **kw)
    _, s_yy = signal.welch(y, detrend="constant", **kw)
    _, _, lines = excitation(exp)
    if lines is None:  # a sweep: every bin of the band, summed in log-spaced bands
        idx = np.nonzero((f >= exp.f_lo_hz - 1e-9) & (f <= exp.f_hi_hz + 1e-9))[0]
        edges = np.geomspace(exp.f_lo_hz, exp.f_hi_hz * (1 + 1e-9), SWEEP_BANDS + 1)
        band_of = np.searchsorted(edges, f[idx], side="right") - 1
        groups = [idx[band_of == b] for b in range(SWEEP_BANDS) if np.any(band_of == b)]
    else:  # a multisine: its lines
        groups = [np.array([k]) for k in lines]
    spectra = {"ry": s_ry, "ru": s_ru, "uy": s_uy, "rr": s_rr, "uu": s_uu, "yy": s_yy}
    s = {k: np.array([v[grp].sum() for grp in groups]) for k, v in spectra.items()}
    freq = np.array([np.exp(np.mean(np.log(f[grp]))) for grp in groups])
    g = s["ry"] / s["ru"]
    h1 = s["uy"] / s["uu"]
    with np.errstate(invalid="ignore", divide="ignore"):
        coh_ry = np.abs(s["ry"]) ** 2 / (s["rr"].real * s["yy"].real)
        coh_ru = np.abs(s["ru"]) ** 2 / (s["rr"].real * s["uu"].real)
    coh_ry, coh_ru = np.nan_to_num(coh_ry), np.nan_to_num(coh_ru)
    good = (coh_ry >= coherence_min) & (coh_ru >= coherence_min) & np.isfinite(g)
    return {
        "frequency_hz": freq,
        "omega_rad_s": 2 * np.pi * freq,
        "bins_per_point": [len(grp) for grp in groups],
        "g": g,
        "h1": h1,
        "coherence_ry": coh_ry,
        "coherence_ru": coh_ru,
        "good": good,
        "segments": sum(excitation(exp)[1]),
    }


# ------------------------------------------------------------------ models
MODELS: dict[str, dict[str, Any]] = {
    "integrator_lag": {
        "form": "K / (s (tau s + 1))",
        "names": ("gain_m_per_vs", "tau_s"),
        "tf": lambda k, tau: ([k], [tau, 1.0, 0.0]),
        "start": lambda k_int, w, ph: (k_int, _lag_from_phase(w, ph)),
    },
    "first_order_lag": {
        "form": "K / (tau s + 1)  (the form of eq. 53)",
        "names": ("gain_m_per_v", "tau_s"),
        "tf": lambda k, tau: ([k], [tau, 1.0]),
        "start": lambda k_int, w, ph: (k_int * 10 / w[0], 10 / w[0]),
    },
    "integrator_resonance": {
        "form": "K wn^2 / (s (s^2 + 2 zeta wn s + wn^2))",
        "names": ("gain_m_per_vs", "omega_n_rad_s", "zeta"),
        "tf": lambda k, wn, z: ([k * wn * wn], [1.0, 2 * z * wn, wn * wn, 0.0]),
        "start": lambda k_int, w, ph: (k_int, _phase_crossing(w, ph, -180.0), 0.3),
    },
}


def _lag_from_phase(w: np.ndarray, phase_deg: np.ndarray) -> float:
    """tau of K / (s (tau s + 1)) from the phase below -180 deg: -90 - atan(w tau)."""
    lag = -90.0 - phase_deg
    use = (lag > 2) & (lag < 80)
    if not use.any():
        return 0.03
    return float(np.clip(np.median(np.tan(np.radians(lag[use])) / w[use]), 1e-3, 1.0))


def _phase_crossing(w: np.ndarray, phase_deg: np.ndarray, level: float) -> float:
    """The first frequency where the phase falls below ``level`` (else 3 x the last)."""
    below = np.nonzero(phase_deg < level)[0]
    return float(w[below[0]]) if len(below) else float(3 * w[-1])


def fit(est: Estimate, name: str) -> ModelFit | None:
    """Least-squares fit of one model to the good bins; None if there are too few."""
    from scipy.optimize import least_squares

    spec = MODELS[name]
    good = est["good"]
    w, g = est["omega_rad_s"][good], est["g"][good]
    if len(w) < len(spec["names"]) + 2:
        return None
    coh = np.minimum(est["coherence_ry"][good], est["coherence_ru"][good])
    weight = np.minimum(np.sqrt(coh / np.maximum(1 - coh, 1e-9)), MAX_WEIGHT)
    weight = weight * _log_spacing(w)
    low = max(1, len(w) // 4)
    k_int = float(np.median(np.abs(g[:low]) * w[:low]))

    def residual(logp: np.ndarray) -> np.ndarray:
        num, den = spec["tf"](*np.exp(logp))
        ratio = np.log(zoh_response(num, den, w) / g)
        return np.concatenate([ratio.real * weight, ratio.imag * weight])

    phase = np.degrees(np.unwrap(np.angle(g)))
    start = np.log(np.clip(spec["start"](k_int, w, phase), 1e-9, 1e6))
    best = least_squares(residual, start, bounds=(LOG_LO, LOG_HI), method="trf", max_nfev=500)
    values = [float(v) for v in np.exp(best.x)]
    num, den = spec["tf"](*values)
    fitted = {
        "form": spec["form"],
        **dict(zip(spec["names"], values, strict=True)),
        "at_bound": bool(
            np.any(np.abs(best.x - LOG_HI) < 1e-3) or np.any(np.abs(best.x - LOG_LO) < 1e-3)
        ),
        "converged": bool(best.success),
        "num": [float(v) for v in num],
        "den": [float(v) for v in den],
        **quality(num, den, est),
    }
    return cast(ModelFit, fitted)  # the parameters' names are the model's (MODELS)


def _log_spacing(w: np.ndarray) -> np.ndarray:
    """sqrt of each point's share of log-frequency, so every decade weighs the same."""
    lw = np.log(w)
    if len(lw) < 2:
        return np.ones_like(lw)
    span = np.gradient(lw)
    return np.sqrt(span / span.mean())


def quality(num: list[float], den: list[float], est: Estimate) -> FitQuality:
    """Fit quality over the good bins: RMS dB and phase error, fit % (1 - RMS relative error)."""
    good = est["good"]
    w, g = est["omega_rad_s"][good], est["g"][good]
    m = zoh_response(num, den, w)
    ratio = m / g
    rel = np.abs(m - g) / np.abs(g)
    return {
        "bins": int(len(w)),
        "rms_mag_error_db": float(np.sqrt(np.mean((20 * np.log10(np.abs(ratio))) ** 2))),
        "rms_phase_error_deg": float(np.sqrt(np.mean(np.degrees(np.angle(ratio)) ** 2))),
        "fit_pct": float(100 * (1 - np.sqrt(np.mean(rel**2)))),
    }


# ------------------------------------------------------------------ beside the estimate
def plant_response(
    est: Estimate,
    exp: Experiment,
    plant: Mapping[str, object],
    mean_pressure_pa: float,
    progress: Progress | None = None,
) -> PlantResponse | None:
    """The bench plant's own sine response at up to COMPARE_POINTS points across the band,
    times the hold's; the goal's verdict needs every point of the band coherent."""

    n = len(est["frequency_hz"])
    if n < 2:
        return None
    idx = np.unique(np.round(np.geomspace(1, n, COMPARE_POINTS)).astype(int) - 1)
    freqs = [float(f) for f in est["frequency_hz"][idx]]
    fr = frequency_response(
        plant_params(plant),
        amplitude_v=exp.amplitude_v,
        frequencies_hz=freqs,
        cycles=4,
        position_m=exp.position_m,
        mean_pressure_pa=mean_pressure_pa,
        progress=(lambda _t, x: progress("plant's sine response", x)) if progress else _quiet,
    )
    w = 2 * np.pi * np.asarray(freqs)
    hold = (1 - np.exp(-1j * w * PERIOD_S)) / (1j * w * PERIOD_S)
    g_plant = (
        np.array(
            [p["gain_m_per_v"] * np.exp(1j * np.radians(p["phase_deg"])) for p in fr["points"]]
        )
        * hold
    )
    g_id = est["g"][idx]
    diff_db = 20 * np.log10(np.abs(g_id) / np.abs(g_plant))
    coh = np.minimum(est["coherence_ry"][idx], est["coherence_ru"][idx])
    return {
        "method": "sim_bridge.characterize.frequency_response: one sine per frequency at the "
        "excitation's amplitude, from rest at the hold position and the trace's mean chamber "
        "pressure, fundamental by least squares; times the 10 ms hold (1 - e^-sT)/(sT)",
        "mean_pressure_pa": mean_pressure_pa,
        "frequency_hz": freqs,
        "mag_db": (20 * np.log10(np.abs(g_plant))).tolist(),
        "phase_deg": np.degrees(np.unwrap(np.angle(g_plant))).tolist(),
        "hard_stop_contact": any(p["hard_stop_contact"] for p in fr["points"]),
        "identified_minus_plant_db": diff_db.tolist(),
        "max_abs_difference_db": float(np.max(np.abs(diff_db))),
        "min_coherence": float(np.min(coh)),
        "band_points_coherent": f"{int(est['good'].sum())}/{n}",
        "within_3db_with_coherence_0_9": bool(
            np.max(np.abs(diff_db)) <= 3.0 and np.min(coh) > 0.9 and bool(est["good"].all())
        ),
    }


def _quiet(task: str, fraction: float) -> None:
    pass


def margins(
    est: Estimate, fitted: ModelFit | None, holding: str, gains: dict[str, int]
) -> dict[str, dict[str, MarginRow]]:
    """Gain and phase margins of the firmware's linear laws (at their defaults, and the
    holding loop's law at its gains) on the fit and on the estimate."""
    import warnings

    import control

    good = est["good"]
    w, g = est["omega_rad_s"][good], est["g"][good]
    out: dict[str, dict[str, MarginRow]] = {}
    laws = [(name, name, Params()) for name in LINEAR_LAWS]
    if holding in LINEAR_LAWS:
        laws.append(("holding_loop", holding, Params(**gains)))
    for law, form, params in laws:
        c = law_tf(form, params)
        row: dict[str, MarginRow] = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if fitted is not None:
                plant = control.sample_system(control.tf(fitted["num"], fitted["den"]), PERIOD_S)
                row["fit"] = _margin_row(control.stability_margins(c * plant))
            if len(w) >= 2:
                frd = control.frd(c(np.exp(1j * w * PERIOD_S)) * g, w)
                m = _margin_row(control.stability_margins(frd))
                m["crossover_in_band"] = bool(
                    m["gain_crossover_rad_s"] is not None
                    and w[0] <= m["gain_crossover_rad_s"] <= w[-1]
                )
                row["measured"] = m
        out[law] = row
    return out


def _margin_row(m: tuple[float, ...]) -> MarginRow:
    gm, pm, _sm, wpc, wgc, _wms = (float(v) for v in m)

    def fin(x: float) -> float | None:
        return x if math.isfinite(x) else None

    return {
        "gain_margin_db": fin(20 * math.log10(gm)) if gm > 0 else None,
        "phase_margin_deg": fin(pm),
        "phase_crossover_rad_s": fin(wpc) if wpc > 0 else None,
        "gain_crossover_rad_s": fin(wgc) if wgc > 0 else None,
    }


# ------------------------------------------------------------------ the command's work
def bench_options(exp: Experiment, setup: Setup, run_dir: Path) -> BenchOptions:
    """One amplitude's bench run: the holding scenario, the excitation, a test plant if any."""

    sc = scenario(exp, setup.controller, setup.holding_gains, setup.plant or {})
    plant: Any = None
    if setup.linear_plant is not None:
        plant = LinearPlant(*setup.linear_plant, position_m=exp.position_m)
    if setup.noise_rms_m > 0:
        if plant is None:
            plant = Plant(plant_params(sc.plant))
        plant = NoisyPosition(plant, setup.noise_rms_m, seed=setup.noise_seed)
    return BenchOptions(
        scenario=sc,
        out_dir=run_dir,
        plots=False,
        excitation=excitation_per_tick(exp, sc.n_ticks).tolist(),
        plant_model=plant,
    )


def run_one(
    exp: Experiment,
    setup: Setup,
    out_dir: Path,
    progress: Progress | None = None,
    bench: engines.Resolved | None = None,
) -> IdentifyRun:
    """Run one amplitude's experiment on the bench, read its trace back, estimate and fit.

    ``bench``: the engine and firmware (None: the bus path, the Python model).
    """

    run_dir = out_dir / f"{exp.kind}-{exp.amplitude_v:g}V"
    opts = bench_options(exp, setup, run_dir)
    sc = opts.scenario
    bench = bench if bench is not None else engines.Resolved("bus", "python", "bus")
    res = engines.run(dataclasses.replace(opts, firmware=bench.firmware), bench.engine)
    data = measured(res.run.records)  # from the frames alone, as a trace holds them
    problems = health(data, exp)
    est = estimate(data, exp, setup.coherence_min)
    fits = {name: fit(est, name) for name in MODELS}
    p_mean = float(np.nanmean((kept(data, exp, "pa") + kept(data, exp, "pb")) / 2))
    y = kept(data, exp, "y")
    beside = None
    if setup.linear_plant is None:
        beside = plant_response(est, exp, setup.plant or {}, p_mean, progress)
    truth: Truth | None = None
    if setup.linear_plant is not None and fits["integrator_lag"] is not None:
        k, tau = setup.linear_plant
        fk, ft = fits["integrator_lag"]["gain_m_per_vs"], fits["integrator_lag"]["tau_s"]
        truth = {
            "gain_m_per_vs": k,
            "tau_s": tau,
            "gain_error_pct": 100 * (fk - k) / k,
            "tau_error_pct": 100 * (ft - tau) / tau,
            "within_5pct": abs(fk - k) <= 0.05 * k and abs(ft - tau) <= 0.05 * tau,
        }

    raw_gains = initial_params(sc).as_dict()
    return {
        "amplitude_v": exp.amplitude_v,
        "run_dir": str(run_dir),
        "trace": str(res.trace_path),
        "metrics": str(res.metrics_path),
        "valid": not problems,
        "problems": problems,
        "excitation_rms_v": float(np.sqrt(np.mean(kept(data, exp, "r") ** 2))),
        "valve_rms_v": float(np.sqrt(np.mean((kept(data, exp, "u")) ** 2))),
        "position_range_m": [float(np.nanmin(y)), float(np.nanmax(y))],
        "mean_chamber_pressure_pa": p_mean,
        "estimate": _estimate_json(est),
        "fits": fits,
        "paper_model_misfit": quality(PAPER_NUM, PAPER_DEN, est) if est["good"].sum() else None,
        "plant_response": beside,
        "truth": truth,
        "margins": margins(est, fits["integrator_lag"], setup.controller, raw_gains),
    }


def _estimate_json(est: Estimate) -> EstimateJson:
    def cplx(z: np.ndarray) -> ComplexResponse:
        return {
            "mag_db": (20 * np.log10(np.abs(z))).tolist(),
            "phase_deg": np.degrees(np.unwrap(np.angle(z))).tolist(),
            "re": z.real.tolist(),
            "im": z.imag.tolist(),
        }

    return {
        "frequency_hz": est["frequency_hz"].tolist(),
        "omega_rad_s": est["omega_rad_s"].tolist(),
        "indirect": cplx(est["g"]),
        "h1": cplx(est["h1"]),
        "coherence_ry": est["coherence_ry"].tolist(),
        "coherence_ru": est["coherence_ru"].tolist(),
        "good": est["good"].tolist(),
        "segments_averaged": est["segments"],
        "bins_per_point": est["bins_per_point"],
    }


@writes_into("out_dir")
def identify(
    experiments: list[Experiment],
    setup: Setup,
    out_dir: Path,
    progress: Progress | None = None,
    engine: str = engines.DEFAULT,
    firmware: str | None = None,
) -> IdentifyReport:
    """Every amplitude's run, identify.json and identify.png in ``out_dir``.

    ``engine``, ``firmware``: the runs' bench engine (:func:`host.bench.engines.resolve`;
    a test plant runs on the bus path).
    """

    if not experiments:
        raise UsageError("no amplitude to identify at")
    for exp in experiments:  # every design checked before anything runs
        sc = scenario(exp, setup.controller, setup.holding_gains, setup.plant or {})
        exp.check(initial_params(sc).exc_limit_mv / 1000)
    if not 0 < setup.coherence_min < 1:
        raise UsageError(f"--coherence-min must be in (0, 1), got {setup.coherence_min:g}")
    if setup.linear_plant is not None and min(setup.linear_plant) <= 0:
        raise UsageError(f"--linear-plant K TAU must both be > 0, got {setup.linear_plant}")
    if not setup.noise_rms_m >= 0:
        raise UsageError(f"--noise-rms-m must be >= 0, got {setup.noise_rms_m:g}")
    bench = engines.resolve(engine, firmware, bench_options(experiments[0], setup, out_dir))
    engines.say(bench)
    runs = []
    for i, exp in enumerate(experiments):
        if progress is not None:
            progress(f"identify {exp.amplitude_v:g} V", i / len(experiments))
        runs.append(run_one(exp, setup, out_dir, progress, bench))
    common = asdict(experiments[0])
    del common["amplitude_v"]
    result: IdentifyReport = {
        "format": FORMAT,
        "version": 1,
        "experiment": common,
        "holding_controller": setup.controller,
        "holding_gains": setup.holding_gains,
        "plant": "linear test plant K / (s (tau s + 1))"
        if setup.linear_plant is not None
        else "the bench's plant (sim_bridge.plant.Plant)",
        "plant_overrides": setup.plant or {},
        "noise_rms_m": setup.noise_rms_m,
        "coherence_min": setup.coherence_min,
        "paper_model": PAPER_MODEL,
        "amplitudes": runs,
        "bench_engine": bench.as_json(),
    }
    result["plot"] = str(plot_bode(result, out_dir))
    write_json(out_dir / "identify.json", result)
    return result
