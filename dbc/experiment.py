"""The experiment on the bus: which scenario the host runs, its tick and payload, per period.

A bench's test automation tells its plant model what to do; here the host
does it in two frames of the database:

- EXPERIMENT (every period, beside SETPOINT): the scenario tick ``k`` and the
  payload on the rod from that tick on.  The plant applies the payload of
  each period from it, so a plant started without the scenario still carries
  the host's load; a trace of the bus holds the payload profile.
- EXPERIMENT_INFO (at tick 0 and once a second, one frame per item): the
  scenario's hash and name, the plant's realism options, and the
  experiment's length in periods.  A node configured for another scenario
  sees another hash and says so; a trace that ends before the length it
  announces is not the whole run.

:func:`info_frames` builds the INFO payloads, :class:`ExperimentListener`
decodes both frames (E2E-checked) into what the nodes and the report need.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import dbc
from dbc import e2e
from dbc.codec import codec

ITEM_HASH = 0
ITEM_NAME_FIRST, ITEM_NAME_LAST = 1, 8
ITEM_SENSOR = 9
ITEM_VALVE = 10
ITEM_TICKS = 11
NAME_CHUNK = 6
"""Characters of the name per EXPERIMENT_INFO frame (48 characters in all)."""
NAME_MAX = NAME_CHUNK * (ITEM_NAME_LAST - ITEM_NAME_FIRST + 1)
"""Bytes for the name, its terminating NUL included (47 characters at most)."""
INFO_EVERY_TICKS = 100
"""EXPERIMENT_INFO is repeated once a second, so a node that joins late learns it."""


@dataclass(frozen=True)
class RealismOptions:
    """The plant's sensor and valve options that EXPERIMENT_INFO carries (SI units)."""

    sensor_noise_std_m: float = 0.0
    sensor_quantum_m: float = 0.0
    sensor_delay_periods: int = 0
    valve_offset_v: float = 0.0
    noise_seed: int = 0


def info_frames(
    scenario_hash: int, name: str, options: RealismOptions, *, ticks: int
) -> list[dict[str, int | float]]:
    """The EXPERIMENT_INFO signal values, one dict per frame (Crc and AliveCounter 0).

    ``ticks``: the experiment's length in periods.  The hash comes last, so a node
    that compares it on arrival already has the name to tell.  The name is
    NUL-terminated (at most ``NAME_MAX - 1`` characters).
    """
    raw = name.encode("ascii", "replace")[: NAME_MAX - 1] + b"\0"
    frames: list[dict[str, int | float]] = []
    for i in range(0, len(raw), NAME_CHUNK):
        chunk = raw[i : i + NAME_CHUNK].ljust(NAME_CHUNK, b"\0")
        frames.append(
            {
                "Item": ITEM_NAME_FIRST + i // NAME_CHUNK,
                "NameChars": int.from_bytes(chunk, "little"),
            }
        )
    frames.append(
        {
            "Item": ITEM_SENSOR,
            "SensorNoiseStd": options.sensor_noise_std_m,
            "SensorQuantum": options.sensor_quantum_m,
            "SensorDelay": options.sensor_delay_periods,
        }
    )
    frames.append(
        {"Item": ITEM_VALVE, "ValveOffset": options.valve_offset_v, "NoiseSeed": options.noise_seed}
    )
    frames.append({"Item": ITEM_TICKS, "ExperimentTicks": ticks})
    frames.append({"Item": ITEM_HASH, "ScenarioHash": scenario_hash})
    return [{"Crc": 0, "AliveCounter": 0, **f} for f in frames]


def encode_info(values: dict[str, int | float], counter: int) -> bytearray:
    """One EXPERIMENT_INFO payload, E2E-protected (cantools: the frame is multiplexed)."""
    msg = dbc.load().get_message_by_frame_id(dbc.EXPERIMENT_INFO_ID)
    data = bytearray(msg.encode(values, strict=True))
    e2e.protect(dbc.e2e_data_id(dbc.EXPERIMENT_INFO_ID), data, counter)
    return data


@dataclass
class ExperimentListener:
    """What the experiment frames seen so far say (frames with a bad length or CRC are counted).

    ``ticks``: scenario tick -> payload (kg) of the EXPERIMENT frames, oldest
    first, at most ``keep`` of them; ``hash``, ``name`` and ``duration_ticks``
    (the experiment's length in periods) from EXPERIMENT_INFO once seen (the
    name when all of its chunks arrived).
    """

    keep: int | None = 64
    ticks: dict[int, float] = field(default_factory=dict)
    hash: int | None = None
    duration_ticks: int | None = None
    options: RealismOptions | None = None
    rejected: int = 0
    _chunks: dict[int, bytes] = field(default_factory=dict)
    _sensor: dict[str, float] = field(default_factory=dict)
    _valve: dict[str, float] = field(default_factory=dict)

    def take(self, can_id: int, data: bytes | bytearray) -> bool:
        """Use one frame if it is an experiment frame; True if it was one (valid or not)."""
        if can_id == dbc.EXPERIMENT_ID:
            c = codec(dbc.EXPERIMENT_ID)
            if len(data) != c.length or not e2e.check(dbc.e2e_data_id(can_id), data):
                self.rejected += 1
                return True
            sig = c.decode(data)
            self.ticks[int(sig["ExperimentTick"])] = float(sig["PayloadMass"])
            if self.keep is not None and len(self.ticks) > self.keep:
                del self.ticks[next(iter(self.ticks))]
            return True
        if can_id == dbc.EXPERIMENT_INFO_ID:
            msg = dbc.load().get_message_by_frame_id(can_id)
            if len(data) != msg.length or not e2e.check(dbc.e2e_data_id(can_id), data):
                self.rejected += 1
                return True
            try:
                info = msg.decode(bytes(data), decode_choices=False)
            except Exception:  # noqa: BLE001 - an item this version does not know
                self.rejected += 1
                return True
            self._take_info(info)  # type: ignore[arg-type]  # a flat dict: not multiplexed further
            return True
        return False

    def _take_info(self, sig: dict[str, int | float]) -> None:
        item = int(sig["Item"])
        if item == ITEM_HASH:
            self.hash = int(sig["ScenarioHash"])
        elif ITEM_NAME_FIRST <= item <= ITEM_NAME_LAST:
            self._chunks[item] = int(sig["NameChars"]).to_bytes(NAME_CHUNK, "little")
        elif item == ITEM_SENSOR:
            self._sensor = {k: sig[k] for k in ("SensorNoiseStd", "SensorQuantum", "SensorDelay")}
        elif item == ITEM_VALVE:
            self._valve = {k: sig[k] for k in ("ValveOffset", "NoiseSeed")}
        elif item == ITEM_TICKS:
            self.duration_ticks = int(sig["ExperimentTicks"])
        if self._sensor and self._valve:
            self.options = RealismOptions(
                float(self._sensor["SensorNoiseStd"]),
                float(self._sensor["SensorQuantum"]),
                int(self._sensor["SensorDelay"]),
                float(self._valve["ValveOffset"]),
                int(self._valve["NoiseSeed"]),
            )

    @property
    def name(self) -> str | None:
        """The scenario's name once its chunks up to the first NUL have arrived."""
        out = b""
        for item in range(ITEM_NAME_FIRST, ITEM_NAME_LAST + 1):
            chunk = self._chunks.get(item)
            if chunk is None:
                return None
            out += chunk
            if b"\0" in chunk:
                break
        return out.split(b"\0", 1)[0].decode("ascii", "replace") or None

    def payload_for(self, tick: int) -> float | None:
        """The payload announced for ``tick``, else the host's latest announced one.

        In lock-step the node's period numbers are the host's, so a period's own
        announcement is found (the latest one stands in for a lost frame). A
        node process counts from its own epoch, which is not the host's: the
        latest announcement is then the host's current period.
        """
        if tick in self.ticks:
            return self.ticks[tick]
        return self.ticks[max(self.ticks)] if self.ticks else None

    def take_all(self, frames: Iterable[tuple[int, bytes]]) -> None:
        for can_id, data in frames:
            self.take(can_id, data)
