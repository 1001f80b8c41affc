"""The live samples as one flat JSON object per tick over UDP, for PlotJuggler and its kin.

Each datagram is one tick's sample (:data:`host.live.stream.Sample`): ``timestamp``
(s from tick 0, the field PlotJuggler's JSON parser takes as the time when told to),
``tick``, and every value by its DBC name in the DBC's unit (``PLANT_FEEDBACK.RodPosition``
in m, ``PLANT_FEEDBACK.PressureA`` in Pa), ``bench.Error`` (m) and the measured DAQ
variables (``daq.<name>``).  A value that is not a number (NaN) is left out: JSON has
no NaN and PlotJuggler's parser stops its server on one.

Sent to 127.0.0.1 only (the bench never talks beyond the loopback), non-blocking:
a datagram the kernel cannot take at once is dropped and counted, never waited for,
and nobody listening costs nothing.  PlotJuggler's UDP server reads at most
:data:`MAX_DATAGRAM` bytes per datagram; a sample is far below (about 900 bytes).
"""

from __future__ import annotations

import json
import math
import socket
from collections.abc import Iterable, Mapping

from host.base.errors import UsageError

HOST = "127.0.0.1"
DEFAULT_PORT = 9870
"""PlotJuggler's UDP server's default port."""
MAX_DATAGRAM = 2048
"""PlotJuggler's UDP server reads this many bytes of a datagram at most."""


def encode(sample: Mapping[str, float]) -> bytes:
    """One sample as a flat JSON object (NaN values left out), ``timestamp`` first."""
    body = {k: v for k, v in sample.items() if not math.isnan(v)}
    if "tick" in body:
        body["tick"] = int(body["tick"])
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()


class UdpStream:
    """Sends samples to ``127.0.0.1:port`` (see the module docstring)."""

    def __init__(self, port: int = DEFAULT_PORT) -> None:
        if not 1 <= port <= 65535:
            raise UsageError(f"--udp: port must be 1..65535, got {port}")
        self.address = (HOST, port)
        self.sent = 0
        self.dropped = 0
        self.too_long = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)

    def send(self, samples: Iterable[Mapping[str, float]]) -> None:
        sock, address = self._sock, self.address
        for sample in samples:
            data = encode(sample)
            if len(data) > MAX_DATAGRAM:
                self.too_long += 1
                continue
            try:
                sock.sendto(data, address)
                self.sent += 1
            except (BlockingIOError, ConnectionRefusedError, OSError):
                self.dropped += 1

    def close(self) -> None:
        self._sock.close()
