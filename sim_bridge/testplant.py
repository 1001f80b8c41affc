"""Known linear test plants for checking identification, with the :class:`~sim_bridge.plant.Plant`
step interface, and measurement noise on any plant's reported position.

- :class:`LinearPlant`: ``x(s)/u(s) = K / (s (tau s + 1))``, an integrator with a
  first-order lag (the low-order form of a valve-cylinder), stepped exactly over
  each 10 ms period with the voltage held (zero-order-hold discretisation by
  scipy), so an estimate of its sampled response can be checked against K and
  tau themselves.  No stops, no pressures (reported at a constant 4 bar).
- :class:`NoisyPosition`: white Gaussian noise of a given RMS on the position a
  plant reports (the sensor), seeded; the plant's own state is untouched.
"""

from __future__ import annotations

import random

import numpy as np

from sim_bridge.plant import PERIOD_S, PlantOutput

REPORTED_PRESSURE_PA = 4e5
"""Chamber pressure a linear plant reports (it has none)."""


class LinearPlant:
    """An integrator with a first-order lag, ``K / (s (tau s + 1))`` m/V, exact per period.

    Parameters
    ----------
    gain_m_per_vs : float > 0
        K, the velocity per volt at steady state (m/(V s)).
    tau_s : float > 0
        The lag's time constant.
    position_m : float
        Initial position (at rest).
    """

    implementation = "linear"
    """What runs, as the metrics name it (a test plant, not the pneumatic model)."""

    def __init__(self, gain_m_per_vs: float, tau_s: float, position_m: float = 0.1) -> None:
        from scipy import signal

        if not (gain_m_per_vs > 0 and tau_s > 0):
            raise ValueError(
                f"linear plant: gain and tau must be > 0, got {gain_m_per_vs}, {tau_s}"
            )
        self.gain_m_per_vs = gain_m_per_vs
        self.tau_s = tau_s
        a = np.array([[0.0, 1.0], [0.0, -1.0 / tau_s]])
        b = np.array([[0.0], [gain_m_per_vs / tau_s]])
        ad, bd, *_ = signal.cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), PERIOD_S, "zoh")
        self._ad = ad
        self._bd = bd[:, 0]
        self._x0 = np.array([position_m, 0.0])
        self.reset()

    def reset(self) -> None:
        self._x = self._x0.copy()
        self.time_s = 0.0

    def output(self) -> PlantOutput:
        return PlantOutput(
            self.time_s,
            float(self._x[0]),
            float(self._x[1]),
            REPORTED_PRESSURE_PA,
            REPORTED_PRESSURE_PA,
            293.15,
            293.15,
            False,
        )

    def step(self, voltage_v: float, payload_kg: float | None = None) -> PlantOutput:
        """Hold ``voltage_v`` for one period (the payload does not act on a linear plant)."""
        self._x = self._ad @ self._x + self._bd * voltage_v
        self.time_s += PERIOD_S
        return self.output()


class NoisyPosition:
    """A plant whose reported position carries white Gaussian noise of ``rms_m`` (seeded)."""

    def __init__(self, plant: object, rms_m: float, seed: int = 0) -> None:
        if not rms_m >= 0:
            raise ValueError(f"noise RMS must be >= 0 m, got {rms_m}")
        self.plant = plant
        self.implementation = getattr(plant, "implementation", "linear")
        self.rms_m = rms_m
        self._rng = random.Random(seed)

    def _noisy(self, out: PlantOutput) -> PlantOutput:
        return out._replace(position_m=out.position_m + self._rng.gauss(0.0, self.rms_m))

    def output(self) -> PlantOutput:
        return self._noisy(self.plant.output())  # type: ignore[attr-defined]

    def step(self, voltage_v: float, payload_kg: float | None = None) -> PlantOutput:
        return self._noisy(self.plant.step(voltage_v, payload_kg=payload_kg))  # type: ignore[attr-defined]
