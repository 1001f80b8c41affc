"""setuptools entry for the compiled part: the C firmware's binding (firmware_c._fwc, cffi).

Everything else is in pyproject.toml.  The extension is optional: where no C compiler
works, the install still succeeds without it, and firmware_c/BUILD_FAILED.txt says why
(firmware_c.binding reports the C twin unavailable with that line).
"""

from __future__ import annotations

import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

NOTE = "BUILD_FAILED.txt"  # firmware_c.BUILD_FAILURE_NOTE (setup.py cannot import the package)


class OptionalBuildExt(build_ext):
    """build_ext that turns a missing or failing C compiler into a note, not a failed install."""

    def run(self) -> None:
        self._failure: str | None = None
        try:
            super().run()
        except Exception as exc:  # no compiler at all, or it failed: install without the C
            self._failed(exc)
        self._note(self._failure)

    def build_extension(self, ext) -> None:  # noqa: ANN001 - setuptools' Extension
        try:
            super().build_extension(ext)
        except Exception as exc:
            self._failed(exc)

    def _failed(self, exc: BaseException) -> None:
        if self._failure is None:
            line = " ".join(str(exc).split()) or type(exc).__name__
            self._failure = f"{type(exc).__name__}: {line}"
            print(f"warning: the C firmware was not built: {self._failure}", file=sys.stderr)

    def _note(self, text: str | None) -> None:
        """Write (or remove, after a good build) the failure note beside the package."""
        roots = [Path(self.build_lib)]
        if self.inplace:
            roots.append(Path(__file__).resolve().parent)
        for root in roots:
            path = root / "firmware_c" / NOTE
            if text is None:
                path.unlink(missing_ok=True)
            else:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(text + "\n")


setup(cmdclass={"build_ext": OptionalBuildExt}, cffi_modules=["firmware_c/build.py:ffibuilder"])
