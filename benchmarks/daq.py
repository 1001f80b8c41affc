"""XCP DAQ: what a measurement costs and carries, and the two firmwares' DTOs compared.

1. **The run with and without --measure** (lock-step paper-tracking, 20 s simulated):
   wall time, median of ``--repeat`` alternated runs each, the ratio measured /
   plain; the DAQ's frames per second, its bus load and the whole bus's at
   500 kbit/s (metrics.json), the DTOs sent and decoded; for the model and the C.
   The DAQ session alone (connect, read the active set, set up, start, stop,
   disconnect, no tick) is timed apart: the fixed part of the extra time.
2. **The slave's event cost**: one control event of a 16-DTO configuration
   (the per-event limit), median time per event, model against C.
3. **pyxcp's decoding rate**: DTOs of a burst sent at once by the slave's
   adapter, decoded by the DAQ master (DTOs/s), the ceiling of what the host
   measures.
4. **Byte-identical DTOs over 10^4 ticks**: the model's and the C's slave on
   the same random traffic (tests/helpers/c_twin.py's NodeTwin), every DTO of
   every event compared.

Prints the figures and the load average; ``--json FILE`` writes them.

    python benchmarks/daq.py [--repeat 3] [--ticks 10000] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from firmware_c import binding  # noqa: E402
from firmware_model import daq  # noqa: E402
from firmware_model import measurements as meas  # noqa: E402
from firmware_model.calibration import Calibration  # noqa: E402
from firmware_model.xcp_slave import XcpSlave  # noqa: E402
from host.base.jsonfile import write_json  # noqa: E402
from host.bench.lockstep import BenchOptions, run  # noqa: E402
from host.gains.daq import DaqMaster, parse_names  # noqa: E402
from host.scenarios.scenario import load  # noqa: E402
from tests.helpers.c_twin import (  # noqa: E402
    NodeTwin,
    RandomBench,
    TwinCalibration,
    TwinSlave,
    random_valid_params,
)
from tests.helpers.daq_rig import DaqRig  # noqa: E402

NAMES = "ilc_memory,pid_integrator,law_output"


def runs(repeat: int) -> dict[str, object]:
    """Wall time of paper-tracking with and without --measure, alternated, per firmware."""
    out: dict[str, object] = {}
    sc = load("paper-tracking")
    measure = tuple(parse_names(NAMES))
    for firmware in ("python", "c"):
        walls: dict[str, list[float]] = {"plain": [], "measured": []}
        figures: dict[str, object] = {}
        with tempfile.TemporaryDirectory() as tmp:
            # a first run, not timed: the compiled plant's cache, the imports, the C's module
            run(BenchOptions(scenario=sc, out_dir=Path(tmp) / "warm", plots=False,
                             firmware=firmware, plant="compiled", measure=measure))  # fmt: skip
            for i in range(repeat):
                for kind in ("plain", "measured"):
                    opts = BenchOptions(
                        scenario=sc,
                        out_dir=Path(tmp) / f"{kind}{i}",
                        plots=False,
                        firmware=firmware,
                        plant="compiled",
                        measure=measure if kind == "measured" else (),
                        epoch_s=0.0,
                    )
                    t0 = time.perf_counter()
                    res = run(opts)
                    walls[kind].append(time.perf_counter() - t0)
                    if kind == "measured":
                        m = res.metrics["measurement"]
                        figures = {k: m[k] for k in ("daq_frames_per_s", "daq_bus_load_pct",
                                                     "bus_load_pct", "dtos_sent",
                                                     "dtos_received", "dtos_lost")}  # fmt: skip
        plain, measured = (statistics.median(walls[k]) for k in ("plain", "measured"))
        out[firmware] = {
            "wall_s_plain_median": round(plain, 3),
            "wall_s_measured_median": round(measured, 3),
            "ratio_measured_over_plain": round(measured / plain, 3),
            "extra_us_per_tick": round((measured - plain) / sc.n_ticks * 1e6, 1),
            **figures,
        }
    return out


def _configured(slave: object, n_dtos: int) -> None:
    """A list of ``n_dtos`` ODTs of one 4-byte entry each, started on the control event."""
    row = meas.MEAS_BY_NAME["law_output_uv"]
    h = slave.handle  # type: ignore[attr-defined]
    cmds = [bytes([0xFF, 0]), bytes([0xD6]), bytes([0xD5, 0, 1, 0]), bytes([0xD4, 0, 0, 0, n_dtos])]
    cmds += [bytes([0xD3, 0, 0, 0, j, 1]) for j in range(n_dtos)]
    for j in range(n_dtos):
        cmds += [bytes([0xE2, 0, 0, 0, j, 0]), bytes([0xE1, 0xFF, 4, 0]) +
                 struct.pack("<I", row.address)]  # fmt: skip
    cmds += [bytes([0xE0, 0x10, 0, 0, 0, 0, 1, 0]), bytes([0xDE, 1, 0, 0])]
    for c in cmds:
        res = h(c)
        assert res is not None and res[0] == 0xFF, (c.hex(), res)


def event_cost(events: int) -> dict[str, object]:
    """Median time of one control event sending EVENT_DTO_LIMIT DTOs, model and C."""
    image = bytes(range(meas.MEAS_SIZE))
    out: dict[str, object] = {}
    slaves = {"python": XcpSlave(Calibration(), locked=False),
              "c": binding.CXcpSlave(binding.CCalibration(), locked=False)}  # fmt: skip
    for name, slave in slaves.items():
        _configured(slave, daq.EVENT_DTO_LIMIT)
        times = []
        for k in range(events):
            t0 = time.perf_counter()
            dtos = slave.daq_event(daq.EVENT_CONTROL, lambda: image, k)
            times.append(time.perf_counter() - t0)
            assert len(dtos) == daq.EVENT_DTO_LIMIT
        out[name] = {"us_per_event_median": round(statistics.median(times) * 1e6, 2)}
    out["ratio_python_over_c"] = round(
        out["python"]["us_per_event_median"] / out["c"]["us_per_event_median"],
        1,  # type: ignore[index]
    )
    return out


def session_cost(repeat: int) -> dict[str, object]:
    """Wall time of a DAQ session with no tick: connect, read the active set, set up, start,
    stop, disconnect (the fixed part of a measured run's extra time)."""
    rows = parse_names(NAMES)
    times = []
    rig = DaqRig("model", seed=9)
    try:
        for _ in range(repeat):
            t0 = time.perf_counter()
            with DaqMaster(rig.master_bus, rows, timeout=2.0) as master:
                master.start()
                master.stop()
            times.append(time.perf_counter() - t0)
    finally:
        rig.close()
    return {"session_s_median": round(statistics.median(times), 3)}


def decode_rate(burst: int) -> dict[str, object]:
    """DTOs/s the DAQ master decodes from a burst the slave's adapter sends at once."""
    rig = DaqRig("model", seed=5)
    try:
        rows = parse_names("law_output,ilc_memory,pid_integrator,error")
        with DaqMaster(rig.master_bus, rows, timeout=2.0) as master:
            master.start()
            sent0 = rig.adapter.dtos_sent
            t0 = time.perf_counter()
            for k in range(burst):
                rig.events.after_tick(stamp=k * 0.01)
            sent = rig.adapter.dtos_sent - sent0
            done = master.wait_for(sent, 60.0)
            wall = time.perf_counter() - t0
            master.stop()
    finally:
        rig.close()
    return {"dtos": sent, "all_decoded": done, "wall_s": round(wall, 3),
            "dtos_per_s": round(sent / wall)}  # fmt: skip


def identical_dtos(ticks: int, seed: int) -> dict[str, object]:
    """The model's and the C's slave on one run's traffic: every DTO compared."""
    rng = random.Random(seed)
    twin = NodeTwin(random_valid_params(rng), timing=False)
    bench = RandomBench(rng, fault_rate=0.03)
    cal = TwinCalibration()
    slave = TwinSlave(cal, locked=False)  # raises Mismatch at the first differing DTO
    rows = [m for m in meas.MEASUREMENTS if not m.name.startswith("timing_")][:12]
    _configured_rows(slave, rows)
    compared = 0
    for k in range(ticks):
        twin.tick(bench.frames())
        img = meas.sample(twin.py)
        assert twin.c.measurement_image() == img
        compared += len(slave.daq_event(daq.EVENT_CONTROL, lambda img=img: img, k))
    return {"ticks": ticks, "dtos_compared": compared, "identical": True}


def _configured_rows(slave: object, rows: list) -> None:
    """One ODT per variable, started on the control event."""
    h = slave.handle  # type: ignore[attr-defined]
    n = len(rows)
    cmds = [bytes([0xFF, 0]), bytes([0xD6]), bytes([0xD5, 0, 1, 0]), bytes([0xD4, 0, 0, 0, n])]
    cmds += [bytes([0xD3, 0, 0, 0, j, 1]) for j in range(n)]
    for j, m in enumerate(rows):
        cmds += [bytes([0xE2, 0, 0, 0, j, 0]),
                 bytes([0xE1, 0xFF, m.size, 0]) + struct.pack("<I", m.address)]  # fmt: skip
    cmds += [bytes([0xE0, 0x10, 0, 0, 0, 0, 1, 0]), bytes([0xDE, 1, 0, 0])]
    for c in cmds:
        res = h(c)
        assert res is not None and res[0] == 0xFF, (c.hex(), res)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=10_000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    load0 = os.getloadavg()
    result = {
        "runs": runs(args.repeat),
        "session_cost": session_cost(5),
        "event_cost": event_cost(2000),
        "decode_rate": decode_rate(2000),
        "identical_dtos": identical_dtos(args.ticks, seed=26),
        "load_average_start": [round(x, 2) for x in load0],
        "load_average_end": [round(x, 2) for x in os.getloadavg()],
    }
    for key, value in result.items():
        print(f"{key}: {value}")
    if args.json is not None:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
