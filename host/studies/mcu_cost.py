"""What the firmware costs on the processor: instructions per control tick and the stack's
high-water mark, per controller, measured on the emulated Cortex-M4 in lock-step.

Each controller runs a scenario in lock-step against the emulated MCU
(``--firmware qemu``, QEMU counting instructions), with no trace written; the
MCU's tick probe (mcu/main.c: every ``fw_node_tick``, from the frames' arrival
in the receive FIFO to the last frame queued) and its painted stack are read from
its memory at the end.  The instruction counts are deterministic: the same sources
and compiler give the same counts on any machine, at any load.  The stack's
high-water mark is not quite: it counts the interrupts too, and where the slcan
line's receive interrupts land in a tick depends on when the host's bytes reach
QEMU, so it moves by a word or more from run to run (:data:`STACK_JITTER_B`).

Against the period: a tick of N instructions is at least N cycles of a
Cortex-M4 (one instruction a cycle at best; loads and taken branches take 2-3,
so silicon may need up to about twice as many), stated as a share of the 10 ms
period at the MPS2 AN386's 25 MHz (250,000 cycles).
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dbc import PERIOD_S
from firmware_c.target import CLOCK_HZ, FIRMWARE_MODULES, FLASH_BYTES, RAM_BYTES, ImageFootprint
from host.base.errors import DeviceError
from host.bench.lockstep import BenchOptions, run
from host.scenarios.scenario import load

PLAN = {
    "ilc": "paper-tracking",
    "pid": "paper-tracking",
    "learning_ilc": "fast-cycle",
    "it2_fuzzy": "paper-tracking",
    "ts_observer": "paper-tracking",
}
"""Each controller's scenario: paper-tracking, and for the learning ILC one with trials to
learn from (its trial-end update is its worst tick)."""
PERIOD_CYCLES = round(CLOCK_HZ * PERIOD_S)


@dataclass(frozen=True)
class ControllerCost:
    """One controller's lock-step run on the emulated MCU."""

    controller: str
    scenario: str
    ticks: int
    instructions_mean: float
    instructions_max: int
    worst_tick: int
    stack_high_water_bytes: int
    stack_bytes: int
    clean: bool

    @property
    def share_of_period(self) -> float:
        """The worst tick's instructions over the 10 ms period's cycles at 25 MHz (>= share)."""
        return self.instructions_max / PERIOD_CYCLES

    def as_dict(self) -> dict[str, object]:
        return {
            **vars(self),
            "period_cycles_at_25mhz": PERIOD_CYCLES,
            "share_of_period": round(self.share_of_period, 5),
        }


def measure(controller: str, scenario: str | None = None) -> ControllerCost:
    """Run ``controller`` (on its :data:`PLAN` scenario unless given) against the emulated MCU."""
    name = scenario or PLAN.get(controller, "paper-tracking")
    sc = load(name).replace(controller=controller)
    with tempfile.TemporaryDirectory() as tmp:
        res = run(
            BenchOptions(
                scenario=sc, out_dir=Path(tmp), trace_name=None, plots=False, firmware="qemu"
            )
        )
    fw = res.metrics["nodes"]["firmware"]
    mcu = fw.get("mcu") or {}
    instr = mcu.get("instructions_per_tick")
    if not instr:
        raise DeviceError(f"{controller}: the emulated MCU's tick probe could not be read")
    return ControllerCost(
        controller=controller,
        scenario=name,
        ticks=int(mcu["ticks"]),
        instructions_mean=float(instr["mean"]),
        instructions_max=int(instr["max"]),
        worst_tick=int(instr["max_tick"]),
        stack_high_water_bytes=int(mcu["stack_high_water_bytes"]),
        stack_bytes=int(mcu["stack_bytes"]),
        clean=bool(res.metrics.get("clean")),
    )


STACK_JITTER_B = 32
"""How far a controller's stack high-water mark may move between two runs of the same
image: one Cortex-M4 exception frame (8 words), the most a receive interrupt landing at
another moment adds.  Measured: up to 16 B (4 runs of each controller: ilc 624 and 640 B,
pid 624 and 640 B, ts_observer 632 and 648 B; the instruction counts the same each time)."""

TABLE_HEAD = "| the Cortex-M4 image, measured | bytes, instructions |"
"""The first line of :func:`summary_table` (how the README's copy is found)."""


def summary_table(fp: ImageFootprint, compiler: str, costs: Sequence[ControllerCost]) -> list[str]:
    """The short table the README shows: the image's flash and RAM, the worst control tick of
    each controller against the period, the stack's high-water mark (Markdown lines)."""
    own = fp.group(FIRMWARE_MODULES).flash
    marks = sorted(c.stack_high_water_bytes for c in costs)
    stack = f"{marks[0]:,} B" if marks[0] == marks[-1] else f"{marks[0]:,}-{marks[-1]:,} B"
    lines = [
        TABLE_HEAD,
        "|---|---:|",
        f"| flash ({compiler} -Os; the firmware's own modules {own:,} B) | "
        f"{fp.flash:,} B = {100 * fp.flash / FLASH_BYTES:.1f} % of 256 KiB |",
        f"| RAM (static data and the {fp.stack_bytes:,} B stack) | "
        f"{fp.ram:,} B = {100 * fp.ram / RAM_BYTES:.1f} % of 64 KiB |",
    ]
    lines += [
        f"| worst tick: {c.controller} ({c.scenario}, {c.ticks:,} ticks) | "
        f"{c.instructions_max:,} instructions = {100 * c.share_of_period:.2f} % of 10 ms at "
        f"{CLOCK_HZ // 1_000_000} MHz |"
        for c in costs
    ]
    lines.append(f"| stack high-water mark after the run | {stack} of {fp.stack_bytes:,} B |")
    return lines
