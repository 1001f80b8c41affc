"""firmware_model is pure: importing all of it pulls in neither can, cantools nor numpy."""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import firmware_model


def test_importing_every_firmware_module_imports_no_bus_codec_or_numeric_library() -> None:
    mods = [f"firmware_model.{m.name}" for m in pkgutil.iter_modules(firmware_model.__path__)]
    assert {"firmware_model.node", "firmware_model.controllers"} <= set(mods)
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        "bad = sorted(n for n in sys.modules if n.split('.')[0] in ('can', 'cantools', 'numpy'))\n"
        "print(','.join(bad))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", f"firmware_model imported: {r.stdout.strip()}"
