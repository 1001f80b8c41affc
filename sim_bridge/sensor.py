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
from collections import deque

from sim_bridge.params import PlantParams


class PositionSensor:
    """Turns the true rod position of each period into the reported one."""

    def __init__(self, params: PlantParams) -> None:
        self.delay = int(params.sensor_delay_periods)
        self.noise_std_m = params.sensor_noise_std_m
        self.quantum_m = params.sensor_quantum_m
        self._rng = random.Random(int(params.noise_seed))
        self._line: deque[float] = deque()

    @property
    def active(self) -> bool:
        return bool(self.delay or self.noise_std_m or self.quantum_m)

    def read(self, true_position_m: float) -> float:
        """The reading of this period (call once per period, in order)."""
        x = true_position_m
        if self.delay:
            self._line.append(x)
            x = self._line[0] if len(self._line) <= self.delay else self._line.popleft()
        if self.noise_std_m:
            x += self._rng.gauss(0.0, self.noise_std_m)
        if self.quantum_m:
            x = round(x / self.quantum_m) * self.quantum_m
        return x
