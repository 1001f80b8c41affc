"""Compile the C firmware outside pip: the strict-warnings check, the replay harness, the footprint.

pip builds the binding (firmware_c/build.py); this module runs the machine's C
compiler on the same sources for the three things the binding cannot show:

* :func:`check_warnings`: every firmware source compiled with
  ``-std=c99 -Wall -Wextra -Wconversion -Werror`` (firmware_c.STRICT_CFLAGS);
* :func:`build_replay`: the replay harness (firmware_c/test/replay.c) with the
  whole firmware, optionally under ``-fsanitize=address,undefined`` with every
  report fatal (host/bench/replay.py drives it);
* :func:`footprint`: ``size`` of the firmware's objects with a board's glue
  (firmware_c/mcu/main.c: the static instances), code and static RAM against a
  Cortex-M4's 256 KiB flash and 64 KiB RAM.  With ``arm-none-eabi-gcc`` on the
  PATH the objects are Cortex-M4 Thumb-2; without it they are this host's, and
  the result says so.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import firmware_c

M4_FLASH_BYTES = 256 * 1024
M4_RAM_BYTES = 64 * 1024
ARM_CC = "arm-none-eabi-gcc"
ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft"]
SANITIZE_FLAGS = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1"]


class BuildError(OSError):
    """The compiler (or ``size``) is missing or refused the sources; the message says which."""


def cc() -> str:
    """The host C compiler: $CC, else cc / gcc on the PATH."""
    given = os.environ.get("CC", "").split()[:1]
    for name in [*given, "cc", "gcc"]:
        found = shutil.which(name)
        if found:
            return found
    raise BuildError("no C compiler found (set CC or put cc/gcc on the PATH)")


def _includes() -> list[str]:
    return [f"-I{d}" for d in [*firmware_c.INCLUDE_DIRS, firmware_c.C_DIR / "mcu"]]


def _run(argv: list[str]) -> subprocess.CompletedProcess[str]:
    try:
        r = subprocess.run(argv, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise BuildError(f"{argv[0]}: {exc}") from None
    if r.returncode != 0:
        first = next((ln for ln in r.stderr.splitlines() if "error" in ln), r.stderr.strip())
        raise BuildError(f"{Path(argv[0]).name} failed: {first}")
    return r


def check_warnings(compiler: str | None = None) -> list[Path]:
    """Compile every firmware source (and the host driver, harness, board glue) with
    firmware_c.STRICT_CFLAGS; the files compiled.  BuildError names the first warning."""
    sources = [
        *firmware_c.FIRMWARE_SOURCES,
        *firmware_c.HOST_SOURCES,
        firmware_c.MCU_EXAMPLE,
        *firmware_c.MCU_PORTABLE,
        firmware_c.REPLAY_HARNESS,
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for src in sources:
            obj = Path(tmp) / f"{src.stem}.o"
            _run([compiler or cc(), *firmware_c.STRICT_CFLAGS, *_includes(), "-c", str(src),
                  "-o", str(obj)])  # fmt: skip
    return sources


def build_replay(out_dir: Path, *, sanitize: bool = False, compiler: str | None = None) -> Path:
    """The replay harness executable in ``out_dir`` (sanitized: every report aborts it)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    exe = out_dir / ("replay-sanitized" if sanitize else "replay")
    flags = SANITIZE_FLAGS if sanitize else ["-O2"]
    sources = [firmware_c.REPLAY_HARNESS, *firmware_c.FIRMWARE_SOURCES, *firmware_c.HOST_SOURCES]
    _run([compiler or cc(), *firmware_c.STRICT_CFLAGS, *flags, *_includes(),
          *map(str, sources), "-o", str(exe)])  # fmt: skip
    return exe


@dataclass
class Footprint:
    """Sizes of the firmware's objects, as ``size`` reports them (bytes)."""

    target: str
    """"cortex-m4" with the ARM cross-compiler, else "host"."""
    compiler: str
    note: str
    objects: dict[str, dict[str, int]] = field(default_factory=dict)
    max_stack_bytes: int | None = None
    """The largest single function's stack frame (gcc -fstack-usage), not a call chain's depth."""
    max_stack_function: str | None = None

    @property
    def text(self) -> int:
        return sum(o["text"] for o in self.objects.values())

    @property
    def data(self) -> int:
        return sum(o["data"] for o in self.objects.values())

    @property
    def bss(self) -> int:
        return sum(o["bss"] for o in self.objects.values())

    @property
    def flash(self) -> int:
        """Code, constants and the initial values of initialised data."""
        return self.text + self.data

    @property
    def static_ram(self) -> int:
        return self.data + self.bss

    def as_dict(self) -> dict[str, Any]:
        return {
            "target": self.target,
            "compiler": self.compiler,
            "note": self.note,
            "objects": self.objects,
            "text": self.text,
            "data": self.data,
            "bss": self.bss,
            "flash_bytes": self.flash,
            "static_ram_bytes": self.static_ram,
            "flash_share_of_cortex_m4": self.flash / M4_FLASH_BYTES,
            "ram_share_of_cortex_m4": self.static_ram / M4_RAM_BYTES,
            "max_stack_bytes": self.max_stack_bytes,
            "max_stack_function": self.max_stack_function,
        }


_SIZE_ROW = re.compile(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+(\S+)$")


def footprint(*, opt: str = "-Os") -> Footprint:
    """Compile the firmware with its board glue (-Os, one section per function) and ``size`` it."""
    arm = shutil.which(ARM_CC)
    if arm is not None:
        compiler, flags, target = arm, ARM_FLAGS, "cortex-m4"
        size = shutil.which("arm-none-eabi-size") or "size"
        note = "Cortex-M4 Thumb-2 objects (arm-none-eabi-gcc)"
    else:
        compiler, flags, target = cc(), [], "host"
        size = shutil.which("size") or "size"
        note = (
            f"no {ARM_CC} here: objects for this host ({os.uname().machine}), not for the M4: "
            "x86-64 code is larger than Thumb-2's, and its pointers take 8 bytes, not 4"
        )
        if size is None:
            raise BuildError("`size` (binutils) not found")
    sources = [*firmware_c.FIRMWARE_SOURCES, firmware_c.MCU_EXAMPLE]
    fp = Footprint(target, Path(compiler).name, note)
    with tempfile.TemporaryDirectory() as tmp:
        objs = []
        for src in sources:
            obj = Path(tmp) / f"{src.stem}.o"
            sections = ["-ffunction-sections", "-fdata-sections", "-fstack-usage"]
            _run([compiler, "-std=c99", opt, *sections, *flags, *_includes(), "-c", str(src),
                  "-o", str(obj)])  # fmt: skip
            objs.append(obj)
        out = _run([size, *map(str, objs)]).stdout
        for line in out.splitlines():
            m = _SIZE_ROW.match(line)
            if m:
                text, data, bss, name = m.groups()
                fp.objects[Path(name).stem] = {
                    "text": int(text),
                    "data": int(data),
                    "bss": int(bss),
                }
        for su in Path(tmp).glob("*.su"):
            for row in su.read_text().splitlines():
                parts = row.split("\t")
                if len(parts) >= 2 and parts[1].isdigit():
                    if fp.max_stack_bytes is None or int(parts[1]) > fp.max_stack_bytes:
                        fp.max_stack_bytes = int(parts[1])
                        fp.max_stack_function = parts[0].rsplit(":", 1)[-1]
    return fp
