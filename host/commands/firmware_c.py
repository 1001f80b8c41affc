"""``pneubench firmware-c``: the C firmware's sources: generate, check, replay, footprint."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import firmware_c as pkg
from firmware_c import STRICT_CFLAGS, codegen
from firmware_c import binding as firmware_c
from firmware_c.toolchain import (
    M4_FLASH_BYTES,
    M4_RAM_BYTES,
    build_replay,
    check_warnings,
    footprint,
)
from host.analysis.trace import read
from host.bench.replay import check_experiment, replay
from host.commands import add_scenario_options
from host.errors import UsageError
from host.jsonfile import write_json, write_text
from host.scenario import load, scenario_hash

ACTIONS = ("status", "generate", "check", "replay", "footprint")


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
        "RAM against a Cortex-M4's 256 KiB flash / 64 KiB RAM.",
        epilog=(
            "examples:\n"
            "  pneubench firmware-c status\n"
            "  pneubench firmware-c generate\n"
            "  pneubench firmware-c check\n"
            "  pneubench run --epoch 0 --out runs/t && pneubench firmware-c replay "
            "runs/t/trace.blf --sanitize\n"
            "  pneubench firmware-c footprint --json footprint.json"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("action", choices=ACTIONS)
    p.add_argument("trace", nargs="?", type=Path, help="replay: a lock-step run's trace")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="generate: write here instead of firmware_c/generated/",
    )

    add_scenario_options(p)
    p.add_argument(
        "--sanitize",
        action="store_true",
        help="replay: build the harness with -fsanitize=address,undefined (every report fatal)",
    )
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the figures")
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


def _generate(out: Path | None) -> int:
    for name, text in codegen.sources().items():
        path = Path(out or codegen.GENERATED_DIR) / name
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
    check_experiment(read(args.trace), scenario_hash(sc))  # before the compiler runs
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
        f"trace's ({res.frames_compared} frames, {res.xcp_compared} XCP responses)"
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
