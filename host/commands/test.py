"""``pneubench test``: the firmware's requirements as bench tests, through pytest.

A thin wrapper: ``pneubench test [--bench FILE] [PYTEST ARGS]`` runs pytest with the
bench-test plugin (:mod:`host.benchtest.plugin`) on the tests given, or on the shipped
suite of the firmware's requirements when none are given; every argument it does not
know goes to pytest as it is (``-n 2``, ``-k safe``, ``--junitxml=out.xml``).  It exits
with the session's worst verdict: PASS 0, FAIL 1, ERROR 2, INCONCLUSIVE 3.
``--init DIR`` copies the suite, its requirements and the example bench files for a team
to start from.
"""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from host.analysis.verdict import Verdict, exit_status
from host.base.errors import StorageError, UnavailableError, UsageError
from host.commands import HelpFormatter

if TYPE_CHECKING:
    import pytest as _pytest

SUITE = "host.benchtest.suite"
BENCHES = "host.benchtest.benches"
SUITE_FILES = ("conftest.py", "requirements.toml")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "test",
        help="run the firmware's requirements as bench tests (pytest)",
        description="Run bench tests with pytest: the shipped suite of the firmware's "
        "requirements, or the tests given, against the bench file chosen (model, c, "
        "process, external, qemu, or a TOML file). Any other argument goes to pytest. Exit "
        "status: PASS 0, FAIL 1, ERROR 2, INCONCLUSIVE 3.",
        epilog=(
            "examples:\n"
            "  pneubench test                          # the shipped suite on the model\n"
            "  pneubench test --bench c -n 2           # on the C build, two workers\n"
            "  pneubench test --bench qemu -n 2        # on the emulated Cortex-M4\n"
            "  pneubench test --bench rig.toml --req 'FW-SAFE-*' --junitxml=safe.xml\n"
            "  pneubench test --init fw-tests          # a copy to start your own from\n"
            "  pneubench test fw-tests/ --bench fw-tests/benches/process.toml"
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--bench",
        default=None,
        metavar="FILE|NAME",
        help="the bench file (TOML), or a shipped one: model (default), c, process, external, "
        "qemu (the emulated Cortex-M4 over slcan)",
    )
    p.add_argument(
        "--init",
        type=Path,
        default=None,
        metavar="DIR",
        help="copy the shipped suite, its requirements and the example bench files into DIR "
        "(which must not exist or be empty) and stop",
    )
    p.set_defaults(func=_do_test, pass_through=True)


def _do_test(args: argparse.Namespace) -> int:
    if args.init is not None:
        return _init(args.init)
    try:
        # deferred: pytest is a test dependency, needed only here
        import pytest
    except ImportError:
        raise UnavailableError(
            "pneubench test needs pytest: pip install 'pneubench[test]'"
        ) from None
    from host.benchtest.plugin import KEY  # deferred: imports pytest

    extra: list[str] = list(getattr(args, "extra", []))
    argv = list(extra)
    if not any(_is_path(a) for a in extra):
        with resources.as_file(resources.files(SUITE)) as suite:
            argv = [str(suite), "-c", str(suite / "pytest.ini"), f"--rootdir={suite}", *argv]
            argv += ["-p", "no:cacheprovider"]
            return _run(pytest, KEY, argv, args.bench)
    return _run(pytest, KEY, argv, args.bench)


def _run(pytest: Any, key: Any, argv: list[str], bench: str | None) -> int:
    if bench is not None:
        argv = ["--bench", bench, *argv]
    grab = _Grab()
    rc = int(pytest.main(argv, plugins=[grab]))
    if rc in (2, 3, 4):  # interrupted, internal error, usage error: pytest said why
        return 130 if rc == 2 else 2
    if rc == 5:
        raise UsageError("no tests were collected (check the paths and -k / --req)")
    plugin = grab.config.stash.get(key, None) if grab.config is not None else None
    verdict = plugin.verdict() if plugin is not None and plugin.results else Verdict.PASS
    return max(exit_status(verdict), 1 if rc == 1 and verdict is Verdict.PASS else 0)


class _Grab:
    """A pytest plugin that keeps the session's config (to read the verdict after the run)."""

    config: _pytest.Config | None = None

    def pytest_configure(self, config: _pytest.Config) -> None:
        self.config = config


def _is_path(arg: str) -> bool:
    """Whether ``arg`` names tests (a .py file, a node id, a folder holding test files), not
    an option's value (an output folder, a bench file)."""
    if arg.startswith("-"):
        return False
    p = Path(arg.split("::")[0])
    if p.is_file():
        return p.suffix == ".py"
    return p.is_dir() and next(p.rglob("test_*.py"), None) is not None


def _init(target: Path) -> int:
    if target.exists() and (not target.is_dir() or any(target.iterdir())):
        raise UsageError(f"--init {target}: exists and is not an empty folder; nothing copied")
    suite = resources.files(SUITE)
    benches = resources.files(BENCHES)
    try:
        (target / "benches").mkdir(parents=True, exist_ok=True)
        copied = []
        for item in sorted(suite.iterdir(), key=lambda p: p.name):
            if (
                item.name.startswith("test_")
                and item.name.endswith(".py")
                or (item.name in SUITE_FILES)
            ):
                (target / item.name).write_bytes(item.read_bytes())
                copied.append(item.name)
        ini = suite.joinpath("pytest.ini").read_text()
        (target / "pytest.ini").write_text(ini + "bench_file = benches/model.toml\n")
        for item in sorted(benches.iterdir(), key=lambda p: p.name):
            if item.name.endswith(".toml"):
                (target / "benches" / item.name).write_bytes(item.read_bytes())
                copied.append(f"benches/{item.name}")
    except OSError as exc:
        raise StorageError(f"--init {target}: {exc}") from None
    print(f"wrote {target}/: pytest.ini, {', '.join(copied)}")
    print(f"next: pneubench test {target}   (or: cd {target} && pytest -n 2)")
    return 0
