"""The shape of identify.json (``pneubench identify``), as types.

:mod:`host.studies.identify` writes it; :func:`host.analysis.figures.bode_figure` draws it.
Types only: the document stays a plain dict at run time.
"""

from __future__ import annotations

from typing import TypedDict

from host.design.ilc import PaperModel


class ComplexResponse(TypedDict):
    """A frequency response per point: magnitude, unwrapped phase, and the complex value."""

    mag_db: list[float]
    phase_deg: list[float]
    re: list[float]
    im: list[float]


class EstimateJson(TypedDict):
    """One amplitude's estimate: the indirect and H1 responses and their coherences."""

    frequency_hz: list[float]
    omega_rad_s: list[float]
    indirect: ComplexResponse
    h1: ComplexResponse
    coherence_ry: list[float]
    coherence_ru: list[float]
    good: list[bool]
    segments_averaged: int
    bins_per_point: list[int]


class FitQuality(TypedDict):
    """How well a transfer function matches the good bins."""

    bins: int
    rms_mag_error_db: float
    rms_phase_error_deg: float
    fit_pct: float


class ModelFit(FitQuality, total=False):
    """One model fitted (identify.json's ``fits``): its form, its parameters (named by
    :data:`MODELS`, so each model has its own), its transfer function and its quality."""

    form: str
    gain_m_per_vs: float
    gain_m_per_v: float
    tau_s: float
    omega_n_rad_s: float
    zeta: float
    at_bound: bool
    converged: bool
    num: list[float]
    den: list[float]


class PlantResponse(TypedDict):
    """The bench plant's own sine response beside the estimate."""

    method: str
    mean_pressure_pa: float
    frequency_hz: list[float]
    mag_db: list[float]
    phase_deg: list[float]
    hard_stop_contact: bool
    identified_minus_plant_db: list[float]
    max_abs_difference_db: float
    min_coherence: float
    band_points_coherent: str
    within_3db_with_coherence_0_9: bool


class MarginRow(TypedDict, total=False):
    """A loop's margins (None: no crossover); ``crossover_in_band`` on the measured one."""

    gain_margin_db: float | None
    phase_margin_deg: float | None
    phase_crossover_rad_s: float | None
    gain_crossover_rad_s: float | None
    crossover_in_band: bool


class Truth(TypedDict):
    """A known test plant beside its fit."""

    gain_m_per_vs: float
    tau_s: float
    gain_error_pct: float
    tau_error_pct: float
    within_5pct: bool


class IdentifyRun(TypedDict):
    """One amplitude of identify.json (``amplitudes``)."""

    amplitude_v: float
    run_dir: str
    trace: str
    metrics: str
    valid: bool
    problems: list[str]
    excitation_rms_v: float
    valve_rms_v: float
    position_range_m: list[float]
    mean_chamber_pressure_pa: float
    estimate: EstimateJson
    fits: dict[str, ModelFit | None]
    paper_model_misfit: FitQuality | None
    plant_response: PlantResponse | None
    truth: Truth | None
    margins: dict[str, dict[str, MarginRow]]


class IdentifyReport(TypedDict, total=False):
    """identify.json: the experiment, the holding loop, every amplitude's run; ``plot`` is
    added once the figure is drawn."""

    format: str
    version: int
    experiment: dict[str, object]
    holding_controller: str
    holding_gains: dict[str, float]
    plant: str
    plant_overrides: dict[str, object]
    noise_rms_m: float
    coherence_min: float
    paper_model: PaperModel
    amplitudes: list[IdentifyRun]
    bench_engine: dict[str, str | None]
    plot: str
