"""The identification experiment's design (what ``pneubench identify`` runs) and its checks.

Kept apart from the estimation (:mod:`host.studies.identify`, numpy and scipy) so that
the command line can show these defaults without importing either.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dbc import PERIOD_S
from host.base.argtypes import Number, count, seconds
from host.base.errors import UsageError
from host.base.options import option

KINDS = ("sweep", "multisine")
FS_HZ = 1.0 / PERIOD_S
DEFAULT_GAINS: dict[str, float] = {"pid_kp": 20.0, "pid_ki": 0.0, "pid_kd": 0.0}
"""The holding loop: the PID law as P-only, 20 V/m (crossover ~0.4 rad/s on this plant)."""


@dataclass(frozen=True)
class Experiment:
    """One identification run (times in s, voltages in V)."""

    kind: str = option("sweep", "--signal", "excitation", choices=KINDS)
    amplitude_v: float = 1.0
    """Peak of the excitation."""
    f_lo_hz: float = 0.5
    f_hi_hz: float = 10.0
    period_s: float = option(
        20.0, "--period", "one sweep / multisine period [s]", type=seconds(600.0), metavar="S"
    )
    periods: int = option(3, "--periods", "periods averaged", type=count(1, 1000), metavar="N")
    """Periods averaged (sweep: after one discarded; multisine: realisations)."""
    position_m: float = option(
        0.1, "--position", "hold position [m]", type=Number(0.0, 0.2, unit="m"), metavar="M"
    )
    lead_in_s: float = 1.0
    seed: int = 1

    def check(self, exc_limit_v: float) -> None:
        """ValueError naming the option for a design that cannot run or estimate."""
        if self.kind not in KINDS:
            raise UsageError(f"--signal must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not 0 < self.amplitude_v <= exc_limit_v:
            raise UsageError(
                f"--amplitudes: {self.amplitude_v:g} V is outside (0, {exc_limit_v:g}] V "
                "(the firmware's exc_limit_mv)"
            )
        nyquist = FS_HZ / 2
        if not 0 < self.f_lo_hz < self.f_hi_hz < nyquist:
            raise UsageError(
                f"--band must satisfy 0 < low < high < {nyquist:g} Hz (the 100 Hz bus's "
                f"Nyquist), got {self.f_lo_hz:g}-{self.f_hi_hz:g}"
            )
        if self.f_lo_hz < 2.0 / self.period_s:
            raise UsageError(
                f"--period {self.period_s:g} s is too short for a band from {self.f_lo_hz:g} Hz "
                f"(needs >= {2.0 / self.f_lo_hz:g} s: two cycles of the lowest frequency)"
            )
        if self.periods < 2:
            raise UsageError(
                f"--periods must be >= 2 (coherence needs averages), got {self.periods}"
            )
        if not 0.01 <= self.position_m <= 0.19:
            raise UsageError(f"--position must be in [0.01, 0.19] m, got {self.position_m:g}")

    @property
    def n_period(self) -> int:
        return round(self.period_s / PERIOD_S)

    @property
    def k_start(self) -> int:
        return round(self.lead_in_s / PERIOD_S)


@dataclass(frozen=True)
class Setup:
    """What every amplitude's run shares."""

    controller: str = option(
        "pid", "--controller", "the firmware law that holds the rod (pid: P-only 20 V/m)"
    )
    gains: dict[str, float] | None = None
    plant: dict[str, Any] | None = None
    linear_plant: tuple[float, float] | None = None
    """(K m/(V s), tau s) of a known linear test plant instead of the bench's."""
    noise_rms_m: float = option(
        0.0,
        "--noise-rms-m",
        "white noise on the reported position, RMS in m",
        type=Number(0.0, 0.01, unit="m"),
        metavar="M",
    )
    coherence_min: float = option(
        0.9,
        "--coherence-min",
        "bins below this coherence are marked poor and not fitted",
        type=Number(0.0, 1.0),
        metavar="C",
    )
    noise_seed: int = 7

    @property
    def holding_gains(self) -> dict[str, float]:
        """The holding loop's parameters: as given, else P-only 20 V/m (DEFAULT_GAINS)."""
        return DEFAULT_GAINS if self.gains is None else self.gains
