"""The pytest plugin: the ``bench`` fixture, requirements as markers, verdicts a CI trusts, reports.

Registered as a ``pytest11`` entry point, so a team's tests are plain pytest files::

    @pytest.mark.requirement("FW-SAFE-01")
    @pytest.mark.faults("silent:node=plant,from=2.0,to=2.5")
    def test_feedback_loss_gives_safe(bench):
        bench.start()
        bench.run_to(2.0)
        bench.expect("NodeState", "==", "SAFE", within=0.03)

Options (``pytest --help``, group "pneubench bench tests"): ``--bench FILE`` (the bench
file, or a shipped one by name; ini ``bench_file``; default ``model``), ``--bench-out
DIR`` (every test's folder: trace, checks, plots; and ``report.html``, ``results.json``;
ini ``bench_out``; default ``bench-results``), ``--requirements FILE`` (ini
``bench_requirements``), ``--req ID`` and ``--req-tag TAG`` (run only the tests of
those requirements; ``FW-SAFE-*`` patterns), ``--inconclusive skip|fail``.

Markers: ``requirement(*ids)``, ``faults(*specs, seed=N)`` (the fault layer's text form,
:mod:`host.interfaces.faultspec`; a test may also parametrize ``bench_faults``).

Verdicts onto pytest: PASS is passed; FAIL (an expectation missed, or the test's own
``assert``) is failed; ERROR (any other exception, a bench that did not start) is failed,
reported as ERROR; INCONCLUSIVE (the bench could not hold what the test needs) is
skipped with the measured reason and shown as ``INCONCLUSIVE`` (letter ``I``), so it is
never a pass and never the firmware's failure; ``--inconclusive fail`` makes it a
failure for a CI that must not let one through.  ``pneubench test`` exits with the
session's worst verdict (PASS 0, FAIL 1, ERROR 2, INCONCLUSIVE 3).

JUnit (``--junitxml``): each test's properties ``requirement`` (one per id), ``verdict``,
``bench``, ``trace``, and per check ``check.N`` (a line) with ``check.N.verdict``,
``.measured``, ``.limit``, ``.unit``, ``.t_s``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from host.analysis.verdict import Check, Verdict, worst
from host.base.errors import PneubenchError

if TYPE_CHECKING:
    from host.benchtest.benchfile import BenchSpec
    from host.benchtest.requirements import Requirements
    from host.benchtest.session import BenchSession
    from host.interfaces.faultspec import FaultSpec

# Deferred imports below say "deferred: light start": pytest loads this plugin in every run
# of the environment, and the bench (the DBC, numpy, the plant) loads only for a bench test.

MARKERS = (
    "requirement(*ids): the requirements this test covers (ids of the requirements file)",
    "faults(*specs, seed=0): faults on the bench's connections (host/interfaces/faultspec.py)",
    "measure(*names, prescaler=1): the firmware's internal variables measured over XCP DAQ "
    "all through the test (host/benchtest/daq.py)",
)
KEY = pytest.StashKey["BenchPlugin"]()
SESSION = pytest.StashKey[Any]()
DEFAULT_OUT = "bench-results"
COLLECTED = ".collected"
"""Each collecting process's ``{nodeid: requirement ids}`` under the output folder: with
xdist the controller collects nothing, and the report needs every test's requirements (the
deselected ones too) to tell a requirement no test covers from one whose tests did not run."""


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("pneubench", "pneubench bench tests")
    g.addoption(
        "--bench", dest="bench_file", default=None, metavar="FILE|NAME",
        help="the bench file (TOML), or a shipped one: model, c, process, external, qemu "
        "(default: ini bench_file, else model)",
    )  # fmt: skip
    g.addoption(
        "--bench-out", dest="bench_out", default=None, metavar="DIR",
        help=f"each test's trace, checks and plots, and report.html (default {DEFAULT_OUT})",
    )  # fmt: skip
    g.addoption(
        "--requirements", dest="bench_requirements", default=None, metavar="FILE",
        help="the requirements file (TOML): the report shows each, covered or not",
    )  # fmt: skip
    g.addoption(
        "--req", dest="bench_req", action="append", default=[], metavar="ID",
        help="run only the tests of this requirement (repeatable; FW-SAFE-* patterns)",
    )  # fmt: skip
    g.addoption(
        "--req-tag", dest="bench_req_tag", action="append", default=[], metavar="TAG",
        help="run only the tests of requirements with this tag (repeatable)",
    )  # fmt: skip
    g.addoption(
        "--inconclusive", dest="bench_inconclusive", choices=("skip", "fail"), default="skip",
        help="an INCONCLUSIVE test is skipped with its reason (default) or failed",
    )  # fmt: skip
    g.addoption(
        "--bench-seed", dest="bench_seed", type=int, default=None, metavar="N",
        help="seed of the faults' random streams (default: the marker's, else 0)",
    )  # fmt: skip
    g.addoption(
        "--no-bench-report", dest="bench_report", action="store_false", default=True,
        help="no plots and no report.html (traces and checks are still kept)",
    )  # fmt: skip
    parser.addini("bench_file", "the bench file (default model)", default=None)
    parser.addini("bench_out", f"the bench tests' output folder (default {DEFAULT_OUT})")
    parser.addini("bench_requirements", "the requirements file", default=None)


def pytest_configure(config: pytest.Config) -> None:
    for line in MARKERS:
        config.addinivalue_line("markers", line)
    # pyxcp warns of "TOML configuration" whenever a .toml is on the command line: a bench file
    config.addinivalue_line(
        "filterwarnings", "ignore:TOML configuration is deprecated:DeprecationWarning"
    )
    plugin = BenchPlugin(config)
    config.stash[KEY] = plugin
    config.pluginmanager.register(plugin, "pneubench-benchtest")
    if not plugin.worker:  # before any xdist worker collects: this session's lists only
        shutil.rmtree(plugin.out / COLLECTED, ignore_errors=True)


def requirement_ids(item: pytest.Item) -> tuple[str, ...]:
    ids: list[str] = []
    for mark in item.iter_markers("requirement"):
        for rid in mark.args:
            if rid not in ids:
                ids.append(str(rid))
    return tuple(ids)


def as_faults(value: object) -> tuple[FaultSpec, ...]:
    """Faults from a marker or a parameter: text (``;``-separated), FaultSpecs, or lists."""
    from host.interfaces.faultspec import FaultSpec, parse_many  # deferred: light start

    if value is None:
        return ()
    if isinstance(value, FaultSpec):
        return (value,)
    if isinstance(value, str):
        return tuple(parse_many(value))
    if isinstance(value, list | tuple):
        return tuple(f for v in value for f in as_faults(v))
    raise pytest.UsageError(f"not a fault: {value!r} (a fault spec such as 'drop:p=0.1')")


def folder_name(nodeid: str) -> str:
    """A test's folder under the output folder, from its node id (the same in every worker)."""
    path, _, rest = nodeid.partition("::")
    stem = Path(path).stem
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", f"{stem}--{rest}").strip("-.")
    return name[:150] or "test"


class BenchPlugin:
    """The plugin's state and hooks (one per pytest process; the controller writes reports)."""

    def __init__(self, config: pytest.Config) -> None:
        self.config = config
        base = config.invocation_params.dir
        out = config.getoption("bench_out") or config.getini("bench_out") or DEFAULT_OUT
        self.out = (base / out).resolve()
        self.bench_name = config.getoption("bench_file") or config.getini("bench_file") or "model"
        self._spec: BenchSpec | None = None
        self.requirements: Requirements | None = None
        self.results: dict[str, Any] = {}
        self.collected: dict[str, tuple[str, ...]] = {}
        self.worker = hasattr(config, "workerinput")

    # -- the bench file and the requirements ---------------------------------------------
    def spec(self) -> BenchSpec:
        if self._spec is None:
            from host.benchtest.benchfile import load  # deferred: light start

            name = self.bench_name
            ini_dir = self.config.inipath.parent if self.config.inipath else None
            if ini_dir is not None and not self.config.getoption("bench_file"):
                candidate = ini_dir / name
                name = str(candidate) if candidate.exists() else name
            try:
                self._spec = load(name)
            except PneubenchError as exc:
                raise pytest.UsageError(str(exc)) from None
        return self._spec

    def load_requirements(self) -> Requirements:
        from host.benchtest.requirements import Requirements, load  # deferred: light start

        if self.requirements is None:
            given = self.config.getoption("bench_requirements")
            path = None
            if given:
                path = self.config.invocation_params.dir / given
            elif self.config.getini("bench_requirements"):
                root = self.config.inipath.parent if self.config.inipath else self.config.rootpath
                path = root / self.config.getini("bench_requirements")
            try:
                self.requirements = load(path) if path is not None else Requirements.of(())
            except PneubenchError as exc:
                raise pytest.UsageError(str(exc)) from None
        return self.requirements

    # -- collection: requirement selection ----------------------------------------------
    @pytest.hookimpl(tryfirst=True)
    def pytest_collection_modifyitems(
        self, session: pytest.Session, config: pytest.Config, items: list[pytest.Item]
    ) -> None:
        from host.benchtest.requirements import check_id, matches  # deferred: light start

        uses = [i for i in items if "bench" in getattr(i, "fixturenames", ()) or requirement_ids(i)]
        if not uses:
            return
        reqs = self.load_requirements()
        for item in uses:
            ids = requirement_ids(item)
            for rid in ids:
                try:
                    check_id(rid, item.nodeid)
                except PneubenchError as exc:
                    raise pytest.UsageError(str(exc)) from None
            self.collected[item.nodeid] = ids
        self._write_collected()
        if any("bench" in getattr(i, "fixturenames", ()) for i in uses):
            spec = self.spec()  # a bench file that cannot be used fails here, before any test
            workers = int(getattr(config, "workerinput", {}).get("workercount", 1))
            if spec.device.firmware == "external" and workers > 1:
                raise pytest.UsageError(
                    f"{spec.label}: an external device is one device on one bus: run its tests "
                    f"one at a time (without -n; {workers} workers were started)"
                )
        patterns = config.getoption("bench_req")
        tags = config.getoption("bench_req_tag")
        if not (patterns or tags):
            return
        tagged = {rid for t in tags for rid in reqs.tagged(t)}
        keep: list[pytest.Item] = []
        drop: list[pytest.Item] = []
        for item in items:
            ids = requirement_ids(item)
            hit = (patterns and matches(ids, patterns)) or bool(tagged & set(ids))
            (keep if hit else drop).append(item)
        if drop:
            config.hook.pytest_deselected(items=drop)
            items[:] = keep

    def _write_collected(self) -> None:
        from host.base.jsonfile import write_json  # deferred: light start

        worker = getattr(self.config, "workerinput", {}).get("workerid", "main")
        write_json(
            self.out / COLLECTED / f"{worker}.json",
            {k: list(v) for k, v in self.collected.items()},
        )

    def all_collected(self) -> dict[str, tuple[str, ...]]:
        """Every test collected in this session (any process) with its requirements."""
        out = dict(self.collected)
        for path in sorted((self.out / COLLECTED).glob("*.json")):
            try:
                data = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            out.update({k: tuple(v) for k, v in data.items()})
        return out

    # -- each test -------------------------------------------------------------------------
    def folder(self, nodeid: str) -> Path:
        return self.out / folder_name(nodeid)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_makereport(
        self, item: pytest.Item, call: pytest.CallInfo[None]
    ) -> Iterator[None]:
        outcome = yield
        report = outcome.get_result()  # type: ignore[attr-defined]
        session = item.stash.get(SESSION, None)
        ids = requirement_ids(item)
        if session is None and not ids:
            return
        report.bench_requirements = list(ids)
        if report.when == "setup":
            if report.failed:
                report.bench_verdict = "ERROR"
            elif report.skipped:
                report.bench_verdict = "SKIPPED"
            return
        if report.when == "teardown":
            if report.failed:
                report.bench_verdict = "ERROR"
            return
        self._judge_call(item, call, report, session, ids)

    def _judge_call(
        self, item: pytest.Item, call: Any, report: Any, session: Any, ids: tuple[str, ...]
    ) -> None:
        from host.benchtest.record import CannotMeasure, Unsupported  # deferred: light start

        verdict = session.verdict if session is not None else Verdict.PASS
        exc = call.excinfo
        where = (str(item.path), item.location[1] or 0)
        if exc is not None and exc.errisinstance(CannotMeasure):
            exc = None  # the bench could not see what the test asked: its INCONCLUSIVE check
            verdict = worst([verdict, Verdict.INCONCLUSIVE])
        if exc is not None:
            if exc.errisinstance(Unsupported):
                report.outcome = "skipped"
                report.longrepr = (*where, f"Skipped: not on this bench: {exc.value}")
                report.bench_verdict = "SKIPPED"
                return
            if exc.errisinstance(pytest.skip.Exception):
                report.bench_verdict = "SKIPPED"
                return
            verdict = worst(
                [verdict, Verdict.FAIL if exc.errisinstance(AssertionError) else Verdict.ERROR]
            )
        elif verdict is Verdict.FAIL and report.passed:  # a FAIL the test caught itself
            report.outcome = "failed"
            report.longrepr = "\n".join(session.judgement.reasons())
        elif verdict is Verdict.INCONCLUSIVE:
            reasons = "; ".join(session.judgement.reasons())
            if self.config.getoption("bench_inconclusive") == "fail":
                report.outcome = "failed"
                report.longrepr = f"INCONCLUSIVE: {reasons}"
            else:
                report.outcome = "skipped"
                report.longrepr = (*where, f"INCONCLUSIVE: {reasons}")
        report.bench_verdict = verdict.name
        item.user_properties.extend(self._properties(ids, verdict, session))

    def _properties(
        self, ids: tuple[str, ...], verdict: Verdict, session: Any
    ) -> list[tuple[str, object]]:
        props: list[tuple[str, object]] = [("requirement", rid) for rid in ids]
        props.append(("verdict", verdict.name))
        if session is None:
            return props
        props += [("bench", session.spec.name), ("trace", str(session.trace_path))]
        for i, j in enumerate(session.judged, start=1):
            c: Check = j.check
            measured = "" if c.measured is None else f"{c.measured:.6g}"
            props.append(
                (
                    f"check.{i}",
                    f"{c.verdict.name}: {c.name}: measured {measured or '-'} {c.unit} "
                    f"(limit {c.limit or '-'}) at {c.t_s if c.t_s is not None else '-'} s: "
                    f"{c.detail}",
                )
            )
            props += [
                (f"check.{i}.verdict", c.verdict.name),
                (f"check.{i}.measured", measured),
                (f"check.{i}.limit", c.limit or ""),
                (f"check.{i}.unit", c.unit),
                (f"check.{i}.t_s", "" if c.t_s is None else f"{c.t_s:g}"),
            ]
        return props

    def pytest_report_teststatus(
        self, report: pytest.TestReport, config: pytest.Config
    ) -> tuple[str, str, tuple[str, dict[str, bool]]] | None:
        verdict = getattr(report, "bench_verdict", None)
        if report.when != "call":
            return None
        if verdict == "INCONCLUSIVE" and report.skipped:
            return "inconclusive", "I", ("INCONCLUSIVE", {"yellow": True})
        if verdict == "ERROR" and report.failed:
            return "error", "E", ("ERROR", {"red": True})
        return None

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        verdict = getattr(report, "bench_verdict", None)
        ids = getattr(report, "bench_requirements", None)
        if ids is None:
            return
        from host.benchtest.report import TestResult  # deferred: light start

        res = self.results.get(report.nodeid)
        if res is None:
            res = self.results[report.nodeid] = TestResult(
                report.nodeid, "PASS", tuple(ids), folder=str(self.folder(report.nodeid))
            )
        res.duration_s += report.duration
        if verdict is not None and (report.when == "call" or verdict in ("ERROR", "SKIPPED")):
            res.verdict = verdict
            if verdict != "PASS":
                res.message = _message(report)

    # -- the end ---------------------------------------------------------------------------
    def pytest_sessionfinish(self, session: pytest.Session, exitstatus: int) -> None:
        if self.worker or not self.results:
            return
        from host.benchtest.report import (  # deferred: light start
            load_checks,
            write_html,
            write_summary,
        )

        reqs = self.load_requirements()
        tests = list(self.results.values())
        for t in tests:
            t.data = load_checks(Path(t.folder)) if t.folder else {}
        names = [t.data["bench"] for t in tests if t.data.get("bench")]
        name = names[0] if names else self.bench_name
        collected = self.all_collected()
        write_summary(tests, reqs, self.out / "results.json", bench=name, collected=collected)
        if self.config.getoption("bench_report"):
            write_html(
                tests, reqs, self.out / "report.html", bench=name, notes=_load_note(),
                collected=collected,
            )  # fmt: skip

    def verdict(self) -> Verdict:
        """The session's worst verdict (PASS for no bench test)."""
        return worst(
            Verdict.parse(t.verdict) for t in self.results.values() if t.verdict != "SKIPPED"
        )

    def pytest_terminal_summary(self, terminalreporter: pytest.TerminalReporter) -> None:
        if self.worker or not self.results:
            return
        from host.benchtest.report import by_requirement  # deferred: light start

        tr = terminalreporter
        reqs = self.load_requirements()
        verdicts = by_requirement(list(self.results.values()), reqs, self.all_collected())
        tr.section("bench tests: verdicts by requirement")
        for rid, (verdict, mine) in verdicts.items():
            title = reqs.by_id[rid].title if rid in reqs.by_id else "(not in the requirements file)"
            n = len(mine)
            tests = f"{n} test{'s' if n != 1 else ''}" if n else "-"
            tr.write_line(f"{rid:<14} {verdict:<13} {tests:<9} {title}")
        for t in self.results.values():
            if t.verdict in ("INCONCLUSIVE", "FAIL", "ERROR"):
                first = t.message.splitlines()[0] if t.message else ""
                first = first.removeprefix(f"{t.verdict}: ")
                tr.write_line(f"{t.verdict}: {t.nodeid}: {first[:200]}")
        tr.write_line(f"session verdict: {self.verdict().name}; results in {self.out}")


def _message(report: Any) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2]).removeprefix("Skipped: ")
    crash = getattr(longrepr, "reprcrash", None)
    if crash is not None:
        return str(crash.message)
    text = str(longrepr) if longrepr else ""
    return text.strip().splitlines()[-1] if text.strip() else ""


def _load_note() -> list[str]:
    try:
        one, five, _ = os.getloadavg()
    except OSError:
        return []
    return [f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"]


@pytest.fixture
def bench_faults(request: pytest.FixtureRequest) -> tuple[FaultSpec, ...]:
    """The test's faults: its ``faults`` markers (parametrize this fixture for others)."""
    return tuple(f for m in request.node.iter_markers("faults") for f in as_faults(list(m.args)))


def _measure_marks(node: pytest.Item) -> tuple[tuple[str, ...], int]:
    """The ``measure`` markers' names and prescaler (one prescaler for the test)."""
    names: list[str] = []
    prescalers = {m.kwargs.get("prescaler", 1) for m in node.iter_markers("measure")} or {1}
    for mark in node.iter_markers("measure"):
        names += list(mark.args)
    if len(prescalers) > 1:
        from host.base.errors import InputError  # deferred: light start

        raise InputError(f"@pytest.mark.measure: one prescaler per test, got {sorted(prescalers)}")
    return tuple(names), prescalers.pop()


@pytest.fixture
def bench(request: pytest.FixtureRequest, bench_faults: object) -> Iterator[BenchSession]:
    """A bench of the test's own (:class:`host.benchtest.session.BenchSession`), built from the
    bench file on a private bus, the test's faults on its connections; its trace, checks and
    plots kept in the test's folder under ``--bench-out``."""
    from host.base.jsonfile import write_json  # deferred: light start
    from host.benchtest.record import Unsupported  # deferred: light start
    from host.benchtest.report import plot_checks  # deferred: light start
    from host.benchtest.session import BenchSession  # deferred: light start

    plugin: BenchPlugin = request.config.stash[KEY]
    node = request.node
    folder = plugin.folder(node.nodeid)
    shutil.rmtree(folder, ignore_errors=True)
    seed = request.config.getoption("bench_seed")
    if seed is None:
        seeds = [m.kwargs["seed"] for m in node.iter_markers("faults") if "seed" in m.kwargs]
        seed = int(seeds[0]) if seeds else 0
    session = BenchSession(plugin.spec(), folder, faults=as_faults(bench_faults), seed=seed)
    node.stash[SESSION] = session
    try:
        names, prescaler = _measure_marks(node)
        if names:
            session.measure(names, prescaler=prescaler)
        session.open()
    except Unsupported as exc:
        session.close()
        pytest.skip(f"not on this bench: {exc}")
    except PneubenchError as exc:
        session.close()
        pytest.fail(f"the bench did not start: {exc}", pytrace=False)
    try:
        yield session
    finally:
        try:
            session.close()
        finally:
            data = session.to_json()
            write_json(folder / "checks.json", data)
            if request.config.getoption("bench_report"):
                plot_checks(session.judged, session.events, session.records, folder)
