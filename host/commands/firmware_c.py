"""``pneubench firmware-c``: the C firmware's sources: generate, check, replay, footprint, and
its Cortex-M4 image: build, footprint by module, instructions per tick."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import firmware_c as pkg
from firmware_c import STRICT_CFLAGS, codegen, target
from firmware_c import binding as firmware_c
from firmware_c.toolchain import (
    M4_FLASH_BYTES,
    M4_RAM_BYTES,
    build_replay,
    check_warnings,
    footprint,
)
from host.analysis.trace import read
from host.base.errors import UnavailableError, UsageError
from host.base.jsonfile import write_json, write_text
from host.bench.replay import check_experiment, check_lockstep, replay
from host.commands import HelpFormatter, add_scenario_options
from host.scenarios.scenario import load, scenario_hash

ACTIONS = ("status", "generate", "check", "replay", "footprint", "build", "cycles")
BOARD_MODULES = ("main", "fw_slcan", "board", "startup", "semihost", "libc")
"""The image's modules beside the firmware's: the runtime (main) and the board."""


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "firmware-c",
        help="the C firmware (firmware_c/): status, generated sources, replay, footprint",
        description="The firmware in C (firmware_c/), the Python model's bit-exact twin. "
        "status: whether it is built here; generate: rewrite the codec (cantools "
        "generate_c_source of the DBC) and the parameter struct (the calibration table); "
        "check: the C compiles warning-free (-std=c99 -Wall -Wextra -Wconversion -Werror) and "
        "the generated files are fresh; replay: feed a lock-step trace into the C alone "
        "(optionally under ASan/UBSan) and compare every frame; footprint: code and static "
        "RAM against a Cortex-M4's 256 KiB flash / 64 KiB RAM (with --target cortex-m4: "
        "the linked image's, by module, from its map file); build --target cortex-m4: the "
        "image for QEMU's mps2-an386 (a Cortex-M4), which `pneubench firmware --target qemu` "
        "runs; cycles: instructions per control tick and the stack's high-water mark per "
        "controller, on the emulated MCU in lock-step.",
        epilog=(
            "examples:\n"
            "  pneubench firmware-c status\n"
            "  pneubench firmware-c generate\n"
            "  pneubench firmware-c check\n"
            "  pneubench run --epoch 0 --out runs/t && pneubench firmware-c replay "
            "runs/t/trace.blf --sanitize\n"
            "  pneubench firmware-c footprint --json footprint.json\n"
            "  pneubench firmware-c build --target cortex-m4 --out build/m4\n"
            "  pneubench firmware-c footprint --target cortex-m4\n"
            "  pneubench firmware-c cycles --json cycles.json\n"
            "  pneubench firmware-c cycles --markdown   # the README's table"
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("action", choices=ACTIONS)
    p.add_argument("trace", nargs="?", type=Path, help="replay: a lock-step run's trace")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="generate: write here instead of firmware_c/generated/; build: the image's "
        "directory (default: the cache, ~/.cache/pneubench/cortex-m4-HASH/)",
    )
    p.add_argument(
        "--target",
        choices=target.TARGETS,
        default=None,
        help="build, footprint: the processor (the MPS2 AN386 board's Cortex-M4, as QEMU "
        "emulates it); footprint without it: the unlinked objects",
    )

    add_scenario_options(p)
    p.add_argument(
        "--sanitize",
        action="store_true",
        help="replay: build the harness with -fsanitize=address,undefined (every report fatal)",
    )
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the figures")
    p.add_argument(
        "--markdown",
        action="store_true",
        help="cycles: also print the README's table (the image's flash and RAM, each "
        "controller's worst tick, the stack's high-water mark)",
    )
    p.set_defaults(func=_do_firmware_c)


def _do_firmware_c(args: argparse.Namespace) -> int:
    if args.action != "replay" and args.trace is not None:
        raise UsageError(f"firmware-c {args.action} takes no trace")
    if args.action == "status":
        return _status()
    if args.action == "generate":
        return _generate(args.out)
    if args.action == "check":
        return _check()
    if args.action == "build":
        return _build(args)
    if args.action == "cycles":
        return _cycles(args)
    if args.action == "footprint" and args.target is not None:
        return _image_footprint(_image(None), args.json)
    if args.action == "replay":
        if args.trace is None:
            raise UsageError("firmware-c replay needs a trace (a lock-step run's trace.blf)")
        return _replay(args)
    return _footprint(args.json)


def _status() -> int:
    if firmware_c.available():
        print(f"C firmware: built ({pkg.C_DIR}), --firmware c and --impl c run it")
        return 0
    print(f"C firmware: unavailable: {firmware_c.unavailable_reason()}")
    return 1


def checkout_generated_dir(cwd: Path | None = None) -> Path:
    """Where ``generate`` writes: the generated/ folder of the pneubench checkout it is run
    from (the working directory, or the checkout an editable install points into), never an
    installed package's; UsageError (one line) where there is no checkout."""
    here = Path.cwd() if cwd is None else cwd
    for root in (here, *here.parents, pkg.C_DIR.parent):
        if (root / "pyproject.toml").is_file() and (root / "firmware_c" / "src").is_dir():
            if "site-packages" not in root.parts and "dist-packages" not in root.parts:
                return root / "firmware_c" / "generated"
    raise UsageError(
        f"firmware-c generate rewrites the generated sources of a pneubench checkout, and "
        f"there is none here ({here}) and this one is installed ({pkg.C_DIR}): run it in a "
        "clone (a plain `pip install .` copies the sources; regenerate in the clone and "
        "install again), or give --out DIR"
    )


def _generate(out: Path | None) -> int:

    target = out if out is not None else checkout_generated_dir()
    for name, text in codegen.sources().items():
        path = Path(target) / name
        write_text(path, text)
        print(f"wrote {path}")
    return 0


def _check() -> int:
    stale = codegen.stale()
    if stale:
        print(
            f"error: stale generated files in {codegen.GENERATED_DIR}: {', '.join(stale)}; "
            "run `pneubench firmware-c generate`",
            file=sys.stderr,
        )
        return 1
    print(f"generated files fresh: {', '.join(codegen.sources())}")
    files = check_warnings()
    print(f"{len(files)} files compile clean with {' '.join(STRICT_CFLAGS)}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    import tempfile

    sc = load(args.scenario)
    if args.controller:
        sc = sc.replace(controller=args.controller)
    records = read(args.trace)
    check_lockstep(records)  # before the compiler runs
    check_experiment(records, scenario_hash(sc))
    with tempfile.TemporaryDirectory() as tmp:
        harness = build_replay(Path(tmp), sanitize=args.sanitize)
        res = replay(args.trace, sc, harness, sanitized=args.sanitize)
    if args.json is not None:
        write_json(args.json, res.as_dict())
    san = "under ASan/UBSan, " if args.sanitize else ""
    if res.sanitizer_report is not None:
        print(f"replay {san}{res.ticks} ticks: the harness failed:", file=sys.stderr)
        print(res.sanitizer_report, file=sys.stderr)
        return 1
    if res.mismatch is not None:
        print(f"replay {san}{res.ticks} ticks: DIFFERS: {res.mismatch}", file=sys.stderr)
        return 1
    report = "no sanitizer report; " if args.sanitize else ""
    print(
        f"replay {san}{res.ticks} ticks: {report}every frame the C firmware sent equals the "
        f"trace's ({res.frames_compared} frames, {res.xcp_compared} XCP responses, "
        f"{res.dtos_compared} DAQ DTOs)"
    )
    return 0


def _footprint(json_path: Path | None) -> int:
    fp = footprint()
    print(f"footprint ({fp.compiler} -Os, {fp.target}): {fp.note}")
    print(f"{'object':18s} {'text':>7s} {'data':>6s} {'bss':>6s}")
    for name, o in fp.objects.items():
        print(f"{name:18s} {o['text']:7d} {o['data']:6d} {o['bss']:6d}")
    print(
        f"{'total':18s} {fp.text:7d} {fp.data:6d} {fp.bss:6d}\n"
        f"flash (text + data) {fp.flash} B = {100 * fp.flash / M4_FLASH_BYTES:.1f} % of 256 KiB; "
        f"static RAM (data + bss) {fp.static_ram} B = {100 * fp.static_ram / M4_RAM_BYTES:.1f} % "
        f"of 64 KiB; largest stack frame {fp.max_stack_bytes} B ({fp.max_stack_function}; "
        "one function's frame, not a call chain's depth)"
    )
    out = fp.as_dict()
    if firmware_c.available():
        ffi = firmware_c.require().ffi
        out["sizeof"] = {t: ffi.sizeof(t) for t in ("fw_node_t", "fw_cal_t", "fw_xcp_t")}
        print(
            "instances (this host's sizeof): "
            + ", ".join(f"{k} {v} B" for k, v in out["sizeof"].items())
        )
    if json_path is not None:
        write_json(json_path, out)
    json.dumps(out)  # plain data only
    return 0


def _image(out: Path | None) -> target.Image:
    """The image (built into ``out``, else the cache's); UnavailableError without a toolchain."""
    try:
        return target.build(out) if out is not None else target.image()
    except target.ToolchainMissing as exc:
        raise UnavailableError(str(exc)) from None
    except target.TargetBuildError as exc:
        raise UnavailableError(f"the Cortex-M4 image does not build: {exc}") from None


def _build(args: argparse.Namespace) -> int:
    if args.target is None:
        raise UsageError("firmware-c build needs --target (cortex-m4)")
    img = _image(args.out)
    print(
        f"built {img.elf} ({img.compiler}, {target.BOARD}; map {img.map_file.name}, sha256 "
        f"{img.sha256[:16]})"
    )
    return _image_footprint(img, args.json)


def _image_footprint(img: target.Image, json_path: Path | None) -> int:
    try:
        fp = target.footprint(img)
    except target.TargetBuildError as exc:
        raise UnavailableError(str(exc)) from None
    print(
        f"footprint of {img.elf.name} ({img.compiler} -Os, Cortex-M4 Thumb-2; the map file, "
        "checked against arm-none-eabi-size)"
    )
    print(f"{'module':16s} {'code':>6s} {'const':>6s} {'data':>5s} {'bss':>6s} {'flash':>6s}")
    order = [
        *(m for m in fp.modules if m in target.FIRMWARE_MODULES),
        *(m for m in BOARD_MODULES if m in fp.modules),
        *(m for m in fp.modules if m not in target.FIRMWARE_MODULES and m not in BOARD_MODULES),
    ]
    for name in order:
        m = fp.modules[name]
        print(f"{name:16s} {m.code:6d} {m.const:6d} {m.data:5d} {m.bss:6d} {m.flash:6d}")
    groups = {
        "the firmware": fp.group(target.FIRMWARE_MODULES),
        "runtime, board": fp.group(set(BOARD_MODULES)),
    }
    print(
        "(main's bss is the firmware's static instances: the node, its calibration pages, "
        "the XCP session, the receive FIFO)"
    )
    for label, g in groups.items():
        print(f"{label:16s} {g.code:6d} {g.const:6d} {g.data:5d} {g.bss:6d} {g.flash:6d}")
    print(
        f"image: flash {fp.flash} B = {100 * fp.flash / target.FLASH_BYTES:.1f} % of 256 KiB "
        f"(padding {fp.flash_padding} B); RAM {fp.ram} B = {100 * fp.ram / target.RAM_BYTES:.1f} "
        f"% of 64 KiB, of which the stack {fp.stack_bytes} B (its high-water mark after a run: "
        "`pneubench firmware-c cycles`)"
    )
    if json_path is not None:
        write_json(
            json_path,
            {"elf": str(img.elf), "sha256": img.sha256, "compiler": img.compiler, **fp.as_dict()},
        )
    return 0


def _cycles(args: argparse.Namespace) -> int:
    # deferred: the lock-step bench, the emulator and its QMP client, which cycles alone needs
    from host.nodes.qemu import prepared_image, require_qemu
    from host.studies import mcu_cost

    require_qemu()
    prepared_image()
    controllers = [args.controller] if args.controller else list(mcu_cost.PLAN)
    scenario = args.scenario if args.scenario != "paper-tracking" or args.controller else None
    print(
        f"instructions per control tick on the emulated Cortex-M4 (QEMU -icount, lock-step; "
        f"the 10 ms period is {mcu_cost.PERIOD_CYCLES} cycles at 25 MHz)"
    )
    print(
        f"{'controller':13s} {'scenario':15s} {'ticks':>6s} {'mean':>7s} {'max':>6s} "
        f"{'at tick':>7s} {'max/period':>10s} {'stack':>6s}"
    )
    rows = []
    costs = []
    for name in controllers:
        c = mcu_cost.measure(name, scenario)
        costs.append(c)
        rows.append(c.as_dict())
        print(
            f"{c.controller:13s} {c.scenario:15s} {c.ticks:6d} {c.instructions_mean:7.1f} "
            f"{c.instructions_max:6d} {c.worst_tick:7d} {100 * c.share_of_period:9.2f}% "
            f"{c.stack_high_water_bytes:5d}B" + ("" if c.clean else "  (run not clean)")
        )
    print(
        "stack: the high-water mark of the painted 4 KiB stack after the run (every "
        "interrupt included); max/period: at one instruction a cycle, a lower bound"
    )
    if args.json is not None:
        write_json(args.json, {"rows": rows})
    if args.markdown:
        img = prepared_image()
        print()
        print("\n".join(mcu_cost.summary_table(target.footprint(img), img.compiler, costs)))
    return 0
