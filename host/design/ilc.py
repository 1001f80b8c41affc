"""The ILC design of eqs. 55-57 for a plant model: lifted plant, rho and sigma, the gains that pass.

For a model P(s) and the period T (``dbc.PERIOD_S``), the lifted plant of
eq. 55 is the lower-triangular Toeplitz matrix of the Markov parameters
``h_k = C A^(k-1) B`` of P's zero-order-hold discretisation (``P1 = h_1``,
``P2 = h_2``).  The paper keeps N = 2 (eq. 57): ``M = [[m0, 0], [m1, m0]]``,
``I - MP = [[a, 0], [-b, a]]`` with ``a = 1 - m0 P1``, ``b = m0 P2 + m1 P1``, and

* eq. 52: ``rho(I - MP) < 1`` (spectral radius, here ``|a|``), read as eq. 57
  does, with the eigenvalue ``a`` itself in ``[0, 1)``: ``0 < m0 P1 <= 1``
  (``|a| < 1`` alone would allow ``m0 P1`` up to 2, with a negative eigenvalue:
  a trial error that alternates in sign; the firmware refuses it too);
* eq. 52: ``sigma((I - MP) / 2) < 1``, sigma the largest singular value (eq. 57
  prints the Frobenius norm, which this module reports beside it);
* the saturation bound of the text after eq. 56: ``|m0|, |m1| <= u_max / stroke``.

This module is the host's one implementation of these numbers (numpy's
eigenvalues and singular values, not the closed forms): ``pneubench design``
and the explanation of a refused commit (:mod:`host.gains.rules`) use it.
The firmware checks the same conditions in exact integers against eq. 53's
nominal P1 = 9.95e-5, P2 = 0.99 P1 (:mod:`firmware_model.calibration`);
:func:`eq53_model` uses exactly those numbers, and the tests hold the two
verdicts equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypedDict, cast

import numpy as np

from dbc import PERIOD_S
from firmware_model import calibration as calib
from host.base.errors import InputError

STROKE_M = calib.STROKE_UM / 1e6
"""The stroke of the saturation bound (0.2 m), as the firmware's check takes it."""
P1_EQ53 = calib.P1_NUM / calib.P_DEN
P2_EQ53 = calib.P2_NUM / calib.P_DEN
PAPER_NUM: list[float] = [0.01]
PAPER_DEN: list[float] = [1.0, 1.0]


class PaperModel(TypedDict):
    """Eq. 53 as identify reports it beside its fits."""

    num: list[float]
    den: list[float]
    description: str


PAPER_MODEL: PaperModel = {
    "num": PAPER_NUM,
    "den": PAPER_DEN,
    "description": "paper eq. 53: 0.01/(s + 1) m/V",
}
"""Eq. 53 as a continuous transfer function (m/V), as identify reports it beside its fits
(:data:`PAPER_NUM` / :data:`PAPER_DEN`)."""


@dataclass(frozen=True)
class Model:
    """A plant model for the design: its Markov parameters at T = 10 ms (m/V)."""

    name: str
    description: str
    markov: tuple[float, ...]
    """h_1, h_2, ... (at least two)."""

    @property
    def p1(self) -> float:
        return self.markov[0]

    @property
    def p2(self) -> float:
        return self.markov[1]


def eq53_model(n: int = 8) -> Model:
    """Eq. 53, P(s) = 0.01/(s + 1), with eq. 55's printed samples: P1 = 9.95e-5, ratio 0.99."""
    ratio = P2_EQ53 / P1_EQ53
    return Model(
        "eq53",
        "paper eq. 53: P(s) = 0.01/(s + 1); eq. 55: P1 = 9.95e-5 m/V, P(k+1)/P(k) = 0.99",
        tuple(P1_EQ53 * ratio**k for k in range(max(n, 2))),
    )


def zoh_response(num: list[float], den: list[float], omega: np.ndarray) -> np.ndarray:
    """Frequency response of the 10 ms zero-order-hold discretisation of num/den."""
    from scipy import signal

    numd, dend, _ = signal.cont2discrete((num, den), PERIOD_S, method="zoh")
    _, h = signal.freqz(np.ravel(numd), dend, worN=omega * PERIOD_S)
    return h


def model_from_tf(name: str, num: list[float], den: list[float], n: int = 8) -> Model:
    """A continuous transfer function (m/V) -> its ZOH Markov parameters at PERIOD_S."""
    from scipy import signal

    a, b, c, _, _ = signal.cont2discrete(signal.tf2ss(num, den), PERIOD_S, method="zoh")
    h = []
    x = b
    for _ in range(max(n, 2)):
        h.append(float((c @ x)[0, 0]))
        x = a @ x
    return Model(name, f"{name}: num {num}, den {den} (ZOH at {PERIOD_S * 1e3:g} ms)", tuple(h))


def lifted(model: Model, n: int) -> np.ndarray:
    """Eq. 55: the N x N lifted plant, ``P[i, j] = h_(i - j + 1)`` below the diagonal."""
    if len(model.markov) < n:
        raise InputError(f"{model.name}: {len(model.markov)} Markov parameters, need {n}")
    p = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            p[i, j] = model.markov[i - j]
    return p


def i_minus_mp(m0: float, m1: float, p1: float, p2: float) -> np.ndarray:
    """``I - M P`` of eq. 57 (N = 2)."""
    m = np.array([[m0, 0.0], [m1, m0]])
    p = np.array([[p1, 0.0], [p2, p1]])
    return np.eye(2) - m @ p


def rho(m0: float, m1: float, p1: float, p2: float) -> float:
    """Spectral radius of ``I - MP`` (eq. 52's first condition)."""
    return float(max(abs(np.linalg.eigvals(i_minus_mp(m0, m1, p1, p2)))))


def sigma(m0: float, m1: float, p1: float, p2: float) -> float:
    """Largest singular value of ``(I - MP) / 2`` (eq. 52's second condition)."""
    return float(np.linalg.norm(i_minus_mp(m0, m1, p1, p2) / 2, 2))


def sigma_frobenius(m0: float, m1: float, p1: float, p2: float) -> float:
    """Eq. 57 as printed: ``sqrt(2 a^2 + b^2) / 2``, the Frobenius norm of ``(I - MP) / 2``."""
    return float(np.linalg.norm(i_minus_mp(m0, m1, p1, p2) / 2, "fro"))


def saturation_gain(u_max_v: float) -> float:
    """The largest |gain| of the saturation bound: u_max / stroke (60 V/m at 12 V)."""
    return u_max_v / STROKE_M


@dataclass(frozen=True)
class Conditions:
    rho: float
    sigma: float
    sigma_frobenius: float
    rho_ok: bool
    sigma_ok: bool
    saturation_ok: bool

    @property
    def ok(self) -> bool:
        return self.rho_ok and self.sigma_ok and self.saturation_ok


def conditions(m0: float, m1: float, model: Model, u_max_v: float) -> Conditions:
    """Eq. 52's two conditions and the saturation bound for gains (m0, m1) on ``model``."""
    r = rho(m0, m1, model.p1, model.p2)
    s = sigma(m0, m1, model.p1, model.p2)
    a = 1.0 - m0 * model.p1  # the eigenvalue of I - MP
    g = saturation_gain(u_max_v)
    return Conditions(
        rho=r,
        sigma=s,
        sigma_frobenius=sigma_frobenius(m0, m1, model.p1, model.p2),
        rho_ok=r < 1.0 and a >= 0.0,
        sigma_ok=s < 1.0,
        saturation_ok=abs(m0) <= g + 1e-12 and abs(m1) <= g + 1e-12,
    )


def m0_interval(model: Model) -> tuple[float, float] | None:
    """The m0 with the eigenvalue ``1 - m0 P1`` in [0, 1): ``0 < m0 P1 <= 1`` (module docstring)."""
    if model.p1 == 0:
        return None
    lo, hi = sorted((0.0, 1.0 / model.p1))
    return lo, hi


def m1_interval(m0: float, model: Model) -> tuple[float, float] | None:
    """The open interval of m1 with sigma < 1 at this m0, or None if there is none.

    sigma is a norm of a matrix affine in m1, so convex in m1: its sub-level set
    is an interval around its minimiser ``m1 = -m0 P2 / P1`` (b = 0), found by
    bracketing and root-finding on :func:`sigma` itself.
    """
    from scipy.optimize import brentq

    p1, p2 = model.p1, model.p2
    centre = -m0 * p2 / p1
    f = lambda m1: sigma(m0, m1, p1, p2) - 1.0  # noqa: E731
    if f(centre) >= 0:
        return None
    ends = []
    for direction in (-1.0, 1.0):
        step = 1.0 / abs(p1)
        while f(centre + direction * step) < 0:
            step *= 2
        ends.append(brentq(f, centre, centre + direction * step, xtol=1e-9, rtol=1e-13))
    return ends[0], ends[1]


class FirmwareVerdict(TypedDict):
    """What the firmware's commit check says of a set (host.gains.rules.firmware_verdict)."""

    accepted: bool
    raw: dict[str, int]
    reason: str | None


class GainRange(TypedDict):
    """For one m0: whether rho < 1, and the m1 with sigma < 1 (within the saturation bound)."""

    m0: float
    rho_ok: bool
    m1_sigma_interval: list[float] | None
    m1_within_saturation: list[float] | None


class DesignModel(TypedDict):
    name: str
    description: str
    markov_m_per_v: list[float]
    p1_m_per_v: float
    p2_m_per_v: float


class DesignGains(TypedDict):
    m0_v_per_m: float
    m1_v_per_m: float
    alpha: float
    u_max_v: float


class DesignConditions(TypedDict):
    rho_lt_1: bool
    sigma_lt_1: bool
    saturation: bool
    alpha_in_0_1: bool


class DesignReport(TypedDict):
    """design.json (``pneubench design``): the model, the gains, eq. 52/57's conditions."""

    model: DesignModel
    period_s: float
    lifted_n: int
    lifted_plant: list[list[float]]
    gains: DesignGains
    i_minus_mp: list[list[float]]
    rho: float
    sigma: float
    sigma_frobenius_as_printed: float
    conditions: DesignConditions
    saturation_gain_v_per_m: float
    m0_rho_interval: list[float] | None
    m0_within_saturation: list[float] | None
    m1_sigma_interval: list[float] | None
    ranges: list[GainRange]
    firmware: FirmwareVerdict | None
    warnings: list[str]


def gain_ranges(model: Model, u_max_v: float, m0_values: list[float]) -> list[GainRange]:
    """For each m0: whether rho < 1, and the m1 with sigma < 1 within the saturation bound."""
    g = saturation_gain(u_max_v)
    out: list[GainRange] = []
    for m0 in m0_values:
        r_ok = 0.0 <= 1.0 - m0 * model.p1 < 1.0
        m1 = m1_interval(m0, model)
        inside = None
        if m1 is not None and r_ok and abs(m0) <= g:
            lo, hi = max(m1[0], -g), min(m1[1], g)
            inside = [lo, hi] if lo <= hi else None
        out.append(
            {
                "m0": m0,
                "rho_ok": r_ok,
                "m1_sigma_interval": None if m1 is None else list(m1),
                "m1_within_saturation": inside,
            }
        )
    return out


def design(
    model: Model,
    *,
    m0: float,
    m1: float,
    alpha: float,
    u_max_v: float,
    n: int,
    firmware: FirmwareVerdict | None = None,
) -> dict[str, object]:
    """Everything ``pneubench design`` reports, as one JSON-ready dict (a :class:`DesignReport`:
    returned as a plain dict, the type its callers read it as).

    ``firmware`` is what the firmware's commit check says of the same gains
    (:func:`host.gains.rules.firmware_verdict`), reported beside the design's
    own conditions, with a warning where the two disagree.
    """
    cond = conditions(m0, m1, model, u_max_v)
    g = saturation_gain(u_max_v)
    m0_rho = m0_interval(model)
    warnings = []
    if not cond.rho_ok:
        warnings.append(
            f"eqs. 52/57: the eigenvalue 1 - m0 P1 = {1 - m0 * model.p1:.4f} is outside [0, 1) "
            f"(rho = {cond.rho:.4f}; needs 0 < m0 P1 <= 1, "
            f"P1 = {model.p1:.4g} m/V)"
        )
    if not cond.sigma_ok:
        warnings.append(f"eq. 52: sigma((I - MP)/2) = {cond.sigma:.4f} >= 1")
    if not cond.saturation_ok:
        warnings.append(
            f"saturation bound: |m0|, |m1| <= u_max / {STROKE_M:g} m = {g:g} V/m, "
            f"got m0 = {m0:g}, m1 = {m1:g}"
        )
    if not 0.0 <= alpha < 1.0:
        warnings.append(f"eq. 52: alpha must be in [0, 1), got {alpha:g}")
    fw = firmware
    if fw is not None and fw["accepted"] != (cond.ok and not warnings):
        warnings.append(
            "the firmware checks against eq. 53's nominal P (P1 = 9.95e-5 m/V), not this "
            f"model's: it would {'accept' if fw['accepted'] else 'refuse'} these gains"
        )
    m0_grid = sorted({*np.linspace(0.0, g, 7)[1:].tolist(), float(m0)})
    report: DesignReport = {
        "model": {
            "name": model.name,
            "description": model.description,
            "markov_m_per_v": list(model.markov),
            "p1_m_per_v": model.p1,
            "p2_m_per_v": model.p2,
        },
        "period_s": PERIOD_S,
        "lifted_n": n,
        "lifted_plant": lifted(model, n).tolist(),
        "gains": {"m0_v_per_m": m0, "m1_v_per_m": m1, "alpha": alpha, "u_max_v": u_max_v},
        "i_minus_mp": i_minus_mp(m0, m1, model.p1, model.p2).tolist(),
        "rho": cond.rho,
        "sigma": cond.sigma,
        "sigma_frobenius_as_printed": cond.sigma_frobenius,
        "conditions": {
            "rho_lt_1": cond.rho_ok,
            "sigma_lt_1": cond.sigma_ok,
            "saturation": cond.saturation_ok,
            "alpha_in_0_1": 0.0 <= alpha < 1.0,
        },
        "saturation_gain_v_per_m": g,
        "m0_rho_interval": None if m0_rho is None else list(m0_rho),
        "m0_within_saturation": None if m0_rho is None else [max(m0_rho[0], -g), min(m0_rho[1], g)],
        "m1_sigma_interval": _opt_list(m1_interval(m0, model)),
        "ranges": gain_ranges(model, u_max_v, m0_grid),
        "firmware": fw,
        "warnings": warnings,
    }
    return cast("dict[str, object]", report)


def _opt_list(x: tuple[float, float] | None) -> list[float] | None:
    return None if x is None else list(x)


def load_identified(path: str, fit: str, amplitude_v: float | None, *, n: int = 8) -> Model:
    """A fitted model of an ``identify.json``: ``fit`` at ``amplitude_v`` (default the first)."""
    import json
    from pathlib import Path

    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON ({exc.msg})") from None
    if not isinstance(doc, dict) or doc.get("format") != "pneubench-identify":
        raise InputError(f"{path}: not an identify.json written by pneubench identify")
    runs = doc["amplitudes"]
    if amplitude_v is None:
        run = runs[0]
    else:
        matches = [r for r in runs if math.isclose(r["amplitude_v"], amplitude_v, rel_tol=1e-6)]
        if not matches:
            have = ", ".join(f"{r['amplitude_v']:g}" for r in runs)
            raise InputError(f"{path}: no run at {amplitude_v:g} V (has {have} V)")
        run = matches[0]
    fits = run["fits"]
    if fit not in fits:
        raise InputError(f"{path}: no fit {fit!r} (has {', '.join(fits)})")
    f = fits[fit]
    return model_from_tf(
        f"{fit} @ {run['amplitude_v']:g} V ({Path(path).name})", f["num"], f["den"], n
    )
