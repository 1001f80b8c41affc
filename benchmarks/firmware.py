"""Cost of the fixed-point firmware beside its float reference, measured in the same run.

Prints, per law, the median cost of one step of the fixed-point law (firmware_model)
and of the float reference (tests/helpers/float_laws.py) on the same error sequence, and their
ratio (goal <= 2).  Then the whole node tick (drain two frames, validate and decode
them, state machine, control step, encode and send two frames) beside a float
"node" doing the same work with the float law and cantools-free float decode, and
beside the C firmware's node tick (firmware_c, issue 17's goal: at least 10x faster
than the Python node's), measured two ways in the same run: the C tick alone (a loop
in C, ``fw_host_run``: the frames' counters and CRCs renewed each tick, no Python in
the loop), and through the bench's binding (firmware_c.binding.CFirmwareNode on the
same in-memory driver and frames as the Python node: the frames cross into C and
back each tick).  The load average is printed with the figures.
Writes the figures as JSON with --json PATH.

    python benchmarks/firmware.py [--repeat 15] [--steps 2000] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import struct
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from firmware_model import codec, e2e  # noqa: E402
from firmware_model.controllers import Ilc58, It2Fuzzy, LearningIlc, Pid, TsObserver  # noqa: E402
from firmware_model.hal import CanFrame, MemoryDriver  # noqa: E402
from firmware_model.node import FirmwareNode  # noqa: E402
from firmware_model.params import Params  # noqa: E402
from host.base.jsonfile import write_json  # noqa: E402
from tests.helpers.float_laws import (  # noqa: E402
    FloatIlc58,
    FloatIt2Fuzzy,
    FloatLearningIlc,
    FloatPid,
    FloatTsObserver,
)

C_SPEED_GOAL = 10.0
"""Issue 17: the C node tick at least this many times faster than the Python node tick."""


def _per_step_ns(fn, n: int, repeat: int) -> float:  # noqa: ANN001
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - t0) / n)
    return statistics.median(samples)


def bench_laws(steps: int, repeat: int) -> dict[str, dict[str, float]]:
    rng = random.Random(3)
    errs = [rng.randint(-20_000, 20_000) for _ in range(steps)]
    errs_m = [e * 1e-6 for e in errs]
    starts = [1 if k % 400 == 0 else 0 for k in range(steps)]
    p = Params()
    out = {}
    for name, fixed, ref, learning in [
        ("ilc58", Ilc58(p), FloatIlc58(p), False),
        ("pid", Pid(p), FloatPid(p), False),
        ("learning_ilc", LearningIlc(p), FloatLearningIlc(p), True),
        ("it2_fuzzy", It2Fuzzy(p), FloatIt2Fuzzy(p), False),
        ("ts_observer", TsObserver(p), FloatTsObserver(p), False),
    ]:
        if learning:

            def run_fixed(f=fixed.step):  # noqa: ANN001
                for e, s in zip(errs, starts, strict=True):
                    f(e, s)

            def run_ref(f=ref.step):  # noqa: ANN001
                for e, s in zip(errs_m, starts, strict=True):
                    f(e, s)
        else:

            def run_fixed(f=fixed.step):  # noqa: ANN001
                for e in errs:
                    f(e)

            def run_ref(f=ref.step):  # noqa: ANN001
                for e in errs_m:
                    f(e)

        fx = _per_step_ns(run_fixed, steps, repeat)
        fl = _per_step_ns(run_ref, steps, repeat)
        out[name] = {"fixed_ns": fx, "float_ns": fl, "ratio": fx / fl}
    return out


class _FloatNode:
    """Same tick work as FirmwareNode with the float law: the float baseline of a tick.

    Scaling as the DBC gives it (position 1 um with offset -1 mm, voltage 1 mV,
    tracking error 10 um), rounded as cantools' Python encoder rounds.
    """

    def __init__(self, driver: MemoryDriver) -> None:
        self.driver = driver
        self.law = FloatIlc58(Params())
        self.pos = 0.0
        self.sp = 0.0
        self.cnt = 0

    def tick(self) -> None:
        for f in self.driver.receive():
            d = f.data
            if len(d) != 8 or d[0] != e2e.crc8(f.can_id, d):
                continue
            if f.can_id == codec.PLANT_FEEDBACK_FRAME_ID:
                m = codec.plant_feedback_unpack(d)
                self.pos = m.rod_position * 1e-06 - 0.001
            elif f.can_id == codec.SETPOINT_FRAME_ID:
                m = codec.setpoint_unpack(d)
                self.sp = m.position_setpoint * 1e-06 - 0.001
        e = self.sp - self.pos
        u = self.law.step(e)
        self.cnt = (self.cnt + 1) & 0xF
        vc = bytearray(codec.valve_command_pack(codec.ValveCommand(0, self.cnt, round(u / 0.001))))
        vc[0] = e2e.crc8(codec.VALVE_COMMAND_FRAME_ID, vc)
        self.driver.send(CanFrame(codec.VALVE_COMMAND_FRAME_ID, bytes(vc)))
        st = bytearray(
            codec.controller_status_pack(
                codec.ControllerStatus(0, self.cnt, 2, 0, 0, round(e / 1e-05), 0, 0, 0)
            )
        )
        st[0] = e2e.crc8(codec.CONTROLLER_STATUS_FRAME_ID, st)
        self.driver.send(CanFrame(codec.CONTROLLER_STATUS_FRAME_ID, bytes(st)))


def _frames(steps: int) -> list[tuple[CanFrame, CanFrame]]:
    out = []
    for k in range(steps):
        c = (k + 1) & 0xF
        sp = bytearray(codec.setpoint_pack(codec.Setpoint(0, c, 1, 0, 0, 61_000)))
        e2e.protect(codec.SETPOINT_FRAME_ID, sp, c)
        pos = 50_000 + 1000 + (k % 7) * 10
        fb = bytearray(codec.plant_feedback_pack(codec.PlantFeedback(0, c, 0, 0, pos, 5000, 5000)))
        e2e.protect(codec.PLANT_FEEDBACK_FRAME_ID, fb, c)
        out.append(
            (
                CanFrame(codec.SETPOINT_FRAME_ID, bytes(sp)),
                CanFrame(codec.PLANT_FEEDBACK_FRAME_ID, bytes(fb)),
            )
        )
    return out


def _c_makers() -> list[tuple[str, object]]:
    from firmware_c import binding as firmware_c

    return [("c_binding_ns", firmware_c.CFirmwareNode)] if firmware_c.available() else []


def bench_c_tick_alone(steps: int, repeat: int) -> float | None:
    """Median ns of one C node tick in a C loop (fw_host_run), or None without the C build."""
    from firmware_c import binding as firmware_c

    if not firmware_c.available():
        return None
    mod = firmware_c.require()
    ffi, lib = mod.ffi, mod.lib
    sp, fb = _frames(1)[0]
    rec = b"".join(
        struct.pack("<HB8s", f.can_id, len(f.data), f.data) for f in (sp, fb)
    )  # the packed records of firmware_c/host/fw_host.h
    samples = []
    for _ in range(repeat):
        node = ffi.new("fw_node_t *")
        host = ffi.new("fw_host_driver_t *")
        lib.fw_host_driver_init(host)
        lib.fw_node_init(node, ffi.addressof(host, "driver"), ffi.NULL, ffi.NULL)
        rx = ffi.new("uint8_t[]", rec)
        t0 = time.perf_counter_ns()
        lib.fw_host_run(node, host, rx, 2, steps)
        samples.append((time.perf_counter_ns() - t0) / steps)
        assert node.state == 2  # RUN: the law ran every tick
    return statistics.median(samples)


def bench_tick(steps: int, repeat: int) -> dict[str, float]:
    frames = _frames(steps)
    res = {}
    makers = [("fixed_ns", FirmwareNode), ("float_ns", _FloatNode), *_c_makers()]
    for name, make in makers:
        samples = []
        for _ in range(repeat):
            drv = MemoryDriver()
            node = make(drv)
            rx = drv.rx
            t0 = time.perf_counter_ns()
            for sp, fb in frames:
                rx.append(sp)
                rx.append(fb)
                node.tick()
                drv.tx.clear()
                rx = drv.rx
            samples.append((time.perf_counter_ns() - t0) / steps)
        res[name] = statistics.median(samples)
    res["ratio"] = res["fixed_ns"] / res["float_ns"]
    c_alone = bench_c_tick_alone(steps, repeat)
    if c_alone is not None:
        res["c_alone_ns"] = c_alone
        res["python_over_c_alone"] = res["fixed_ns"] / c_alone
        res["python_over_c_binding"] = res["fixed_ns"] / res["c_binding_ns"]
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15, help="timed repetitions (median taken)")
    ap.add_argument("--steps", type=int, default=2000, help="steps per repetition")
    ap.add_argument("--json", type=Path, help="write the figures to this JSON file")
    a = ap.parse_args(argv)
    if a.repeat < 1 or a.steps < 1:
        print("error: --repeat and --steps must be >= 1", file=sys.stderr)
        return 2
    laws = bench_laws(a.steps, a.repeat)
    tick = bench_tick(a.steps, a.repeat)
    print(f"{'':14s} {'fixed us':>9s} {'float us':>9s} {'ratio':>6s}   (medians of {a.repeat})")
    for name, r in laws.items():
        print(f"{name:14s} {r['fixed_ns'] / 1e3:9.3f} {r['float_ns'] / 1e3:9.3f} {r['ratio']:6.2f}")
    print(
        f"{'node tick':14s} {tick['fixed_ns'] / 1e3:9.3f} {tick['float_ns'] / 1e3:9.3f} "
        f"{tick['ratio']:6.2f}"
    )
    load = os.getloadavg()
    if "c_alone_ns" in tick:
        ratio = tick["python_over_c_alone"]
        print(
            f"\nnode tick, Python model {tick['fixed_ns'] / 1e3:.3f} us; C firmware "
            f"{tick['c_alone_ns'] / 1e3:.3f} us alone (a loop in C), "
            f"{tick['c_binding_ns'] / 1e3:.3f} us through the binding"
        )
        print(
            f"goal: the C node tick >= {C_SPEED_GOAL:g}x faster than the Python node tick: "
            f"{ratio:.1f}x, {'met' if ratio >= C_SPEED_GOAL else 'NOT met'} "
            f"(through the binding, frames crossing each tick: "
            f"{tick['python_over_c_binding']:.1f}x)"
        )
    else:
        from firmware_c import binding as firmware_c

        print(f"\nC firmware: not measured ({firmware_c.unavailable_reason()})")
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if a.json:
        write_json(
            a.json,
            {
                "laws": laws,
                "node_tick": tick,
                "repeat": a.repeat,
                "steps": a.steps,
                "load_average": list(load),
            },
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
