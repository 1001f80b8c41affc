"""The rod position sensor between the plant and the bus: delay, noise, quantisation.

The plant computes the true position; a real rig's sensor reports it later,
noisier and coarser.  :class:`PositionSensor` applies, in this order:

1. a transport delay of ``sensor_delay_periods`` whole periods (the reading
   of period k is the true position of period k - d; the first d readings
   repeat the initial position);
2. Gaussian noise of standard deviation ``sensor_noise_std_m``, from a
   generator seeded with ``noise_seed`` (the same seed gives the same run);
3. rounding to ``sensor_quantum_m`` (half to even, as Python's round).

With every option at its default (0) a reading is the true position itself,
bit for bit.
"""

from __future__ import annotations

import random

from sim_bridge.params import PlantParams


class PositionSensor:
    """Turns the true rod position of each period into the reported one."""

    def __init__(self, params: PlantParams) -> None:
        self.delay = int(params.sensor_delay_periods)
        self.noise_std_m = params.sensor_noise_std_m
        self.quantum_m = params.sensor_quantum_m
        self._rng = random.Random(int(params.noise_seed))
        self._line = [0.0] * (self.delay + 1)
        self._reads = 0

    @property
    def active(self) -> bool:
        return bool(self.delay or self.noise_std_m or self.quantum_m)

    def read(self, true_position_m: float) -> float:
        """The reading of this period (call once per period, in order)."""
        x = true_position_m
        if self.delay:
            x = delayed(self._line, self._reads, x, self.delay)
        self._reads += 1
        if self.noise_std_m:
            x += self._draw()
        if self.quantum_m:
            x = quantised(x, self.quantum_m)
        return x

    def _draw(self) -> float:
        return self._rng.gauss(0.0, self.noise_std_m)

    def noise(self, n: int) -> list[float]:
        """The noise of the next ``n`` readings, drawn now (0.0 each without noise).

        The compiled bench loop reads the sensor with these draws: the
        generator, its seed and the order of the draws are this class's.
        """
        return [self._draw() for _ in range(n)] if self.noise_std_m else [0.0] * n


# module-level functions of floats and lists: the compiled bench loop
# (host/bench/kernel_loop.py) compiles these same functions
def delayed(line: list[float], count: int, x: float, delay: int) -> float:
    """Reading ``count`` (from 0) of a sensor ``delay`` >= 1 periods late: the true position
    ``delay`` readings ago, the first one's until there is one.

    ``line`` holds the last ``delay + 1`` true positions (written here, ``x`` into it).
    """
    n = delay + 1
    line[count % n] = x
    return line[0] if count < delay else line[(count - delay) % n]


def quantised(x: float, quantum_m: float) -> float:
    """``x`` rounded to a multiple of ``quantum_m`` (half to even, as Python's round)."""
    return round(x / quantum_m) * quantum_m
