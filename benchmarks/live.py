"""What a live page costs the bench: lock-step speed and real-time timing, with and without a page.

Issue 27 asks that a slow or closed browser cost the bench nothing, measured.  One process
serves the live page (:func:`host.live.server.make_server`, Bokeh's server on its own
thread, as ``pneubench live`` runs it: the same process, the same interpreter lock as the
bench) and runs on it, one after the other, in rounds (each round runs every condition
once, so that a change of the machine's load falls on every condition alike):

1. lock-step paper-tracking at ``--speed max`` for ``--ticks`` ticks; figure: ticks per
   second of the bench's own wall time (metrics.json's ``wall_time_s``), under (a page is
   opened before its run starts, and follows the new run as a person's tab would)
   - ``bare``: the same run with no live view at all (:class:`host.live.runs.LockstepRun`
     alone: no feed, no judge): what the live view itself costs, page or none;
   - ``none``: no page (the baseline: the live view's feed and judge, Bokeh's server up);
   - ``page``: a page open in headless Chromium all the run (the browser's own connection);
   - ``closed``: a page open, closed when the run is half done;
   - ``stalled``: a page open, then the whole browser stopped (SIGSTOP of its process
     group): a client that never reads again; continued after the run;
2. ``--processes`` (one process per node, real time, 1x) for ``--rt-duration`` s, under
   ``none``, ``page`` and ``stalled``; figures: the run's deadline misses and the worst
   node's period error p99 (metrics.json's ``timing``).

Ratios are each condition's median over the rounds against the ``none`` median of the same
run (and, lock-step, the ``bare`` one).  The load average is recorded before and after, and
with each run.  Each lock-step run also says where the CPU went: seconds of CPU time of each
of the process's threads (the bench's loop ``live-run``, the view's ``live-feed`` and
``live-judge``, Bokeh's server ``bokeh``, the rest summed as ``other``) and of the whole
headless Chromium (every process of its group), over the run.  In the bench's process every
thread holds the same interpreter lock, so the other threads' CPU time is time the bench's
loop could not run; the browser's competes for the machine's cores.

Usage: python benchmarks/live.py [--rounds 3] [--ticks 20000] [--rt-duration 20] [--rt-rounds 1]
       [--json FILE]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dbc import PERIOD_S  # noqa: E402
from host.live.runs import LockstepRun  # noqa: E402
from host.live.server import free_port, make_server  # noqa: E402
from host.live.session import LiveBench, RunRequest  # noqa: E402

WAIT_S = 600.0
"""Bounds every wait on a run or a page (a hung bench only)."""
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update"]  # fmt: skip


class Server:
    """The live page's Bokeh server on a thread of its own (its own event loop)."""

    def __init__(self, bench: LiveBench) -> None:
        self.bench = bench
        self.url = ""
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="bokeh", daemon=True)
        self._thread.start()
        if not self._ready.wait(60):
            raise SystemExit("the Bokeh server did not start within 60 s")

    def _serve(self) -> None:
        asyncio.set_event_loop(asyncio.new_event_loop())
        self.server = make_server(self.bench, 0)
        self.server.start()
        self.url = f"http://127.0.0.1:{self.server.port}/"
        self._ready.set()
        self.server.io_loop.start()

    def close(self) -> None:
        self.server.io_loop.add_callback(self.server.io_loop.stop)
        self._thread.join(10)


THREADS = ("live-run", "live-feed", "live-judge", "bokeh")
"""The threads whose CPU time is told by name (the rest is summed as ``other``)."""
CLK_TCK = os.sysconf("SC_CLK_TCK")
Mark = tuple[dict[str, float], dict[int, tuple[str, float]]]
"""CPU seconds of the threads ended (by name) and of those running (by id), at a time."""


class ThreadClock:
    """CPU time by thread name: each thread's own at its end (``time.thread_time``, through a
    wrapper of ``threading.Thread.run``), the ones still running read from /proc."""

    def __init__(self) -> None:
        self.ended: dict[str, float] = {}
        self._lock = threading.Lock()
        run = threading.Thread.run
        clock = self

        def timed_run(thread: threading.Thread) -> None:
            try:
                run(thread)
            finally:
                with clock._lock:
                    name = thread.name
                    clock.ended[name] = clock.ended.get(name, 0.0) + time.thread_time()

        threading.Thread.run = timed_run  # type: ignore[method-assign]

    @staticmethod
    def running() -> dict[int, tuple[str, float]]:
        out = {}
        for t in threading.enumerate():
            if t.native_id is None:
                continue
            try:
                with open(f"/proc/self/task/{t.native_id}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            out[t.native_id] = (t.name, (int(fields[11]) + int(fields[12])) / CLK_TCK)
        return out

    def mark(self) -> Mark:
        with self._lock:
            return dict(self.ended), self.running()

    def since(self, mark: Mark) -> dict[str, float]:
        """CPU seconds by name since ``mark`` (threads that were running then counted from it)."""
        ended0, running0 = mark
        now = self.running()
        by: dict[str, float] = {}
        with self._lock:
            for name, v in self.ended.items():
                by[name] = by.get(name, 0.0) + v - ended0.get(name, 0.0)
        for tid, (name, v) in now.items():
            before = running0.get(tid, (name, 0.0))[1]
            by[name] = by.get(name, 0.0) + v - before
        for tid, (name, v) in running0.items():  # ended since the mark: counted in ``ended``
            if tid not in now:
                by[name] = by.get(name, 0.0) - v
        named = {n: round(by.pop(n, 0.0), 3) for n in THREADS}
        named["other"] = round(sum(by.values()), 3)
        return named


def group_cpu(pgid: int) -> float:
    """CPU seconds of every live process of group ``pgid`` (and the children each reaped)."""
    total = 0
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid:
            total += sum(int(x) for x in fields[11:15])
    return total / CLK_TCK


class Browser:
    """Headless Chromium started here (its own process group, so it can be stopped whole),
    driven over CDP by Playwright."""

    def __init__(self, pw: Any) -> None:
        exe = shutil.which("chromium") or shutil.which("chromium-browser")
        if exe is None:
            raise SystemExit("no chromium: apt-get install chromium")
        self.profile = tempfile.mkdtemp(prefix="live-bench-chromium-")
        port = free_port()
        self.proc = subprocess.Popen(
            [exe, *CHROMIUM_ARGS, f"--remote-debugging-port={port}",
             f"--user-data-dir={self.profile}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        deadline = time.monotonic() + 60
        while True:
            try:
                self.cdp = pw.chromium.connect_over_cdp(f"http://127.0.0.1:{port}")
                break
            except Exception:  # noqa: BLE001 - not listening yet
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise
                time.sleep(0.5)
        self.context = self.cdp.contexts[0]

    def open(self, url: str) -> Any:
        page = self.context.new_page()
        page.set_default_timeout(WAIT_S * 1000)
        page.goto(url)
        page.wait_for_function(  # the page is up: its state table drawn
            "() => { const d = window.Bokeh && Bokeh.documents[0];"
            " return d && d.get_model_by_name('state_table') }"
        )
        return page

    def stop(self) -> None:
        os.killpg(self.proc.pid, signal.SIGSTOP)

    def cont(self) -> None:
        os.killpg(self.proc.pid, signal.SIGCONT)

    def close(self) -> None:
        self.cont()
        try:
            self.cdp.close()
        except Exception:  # noqa: BLE001 - a browser that was stopped may not answer
            pass
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        shutil.rmtree(self.profile, ignore_errors=True)


def bare_run(req: RunRequest, out: Path, meter: Meter | None) -> dict[str, Any]:
    """The lock-step run of ``req`` with no live view (no feed, no judge); its metrics.json."""
    run = LockstepRun(req.scenario_obj(), out, speed=req.speed, firmware=req.firmware)
    if meter is not None:
        meter.start()
    run.start()
    if not run.join(WAIT_S):
        raise SystemExit(f"a bare run did not end within {WAIT_S:g} s")
    if meter is not None:
        meter.stop()
    if run.result is None:
        raise SystemExit(f"the bare run failed: {run.error}")
    return run.result.metrics


def one_run(bench: LiveBench, req: RunRequest, condition: str, browser: Browser | None,
            url: str, meter: Meter | None = None) -> dict[str, Any]:  # fmt: skip
    """One run under ``condition``; its metrics.json.

    The page is opened (and, ``stalled``, the browser stopped) before the run starts, so
    that the whole run is under the condition; an open page follows each new run."""
    if condition == "bare":
        return bare_run(req, bench.out_root / f"bare-{time.monotonic_ns()}", meter)
    page = None
    stopped = False
    try:
        if condition != "none":
            assert browser is not None
            page = browser.open(url)
            if condition == "stalled":
                browser.stop()
                stopped = True
        if meter is not None:
            meter.start()
        run = bench.start(req)
        if condition == "closed":
            half = req.scenario_obj().n_ticks // 2
            deadline = time.monotonic() + WAIT_S
            while run.ticks() < half and not run.ended and time.monotonic() < deadline:
                time.sleep(0.01)
            assert page is not None
            page.close()
            page = None
        if not bench.wait(WAIT_S):
            raise SystemExit(f"a {condition} run did not end within {WAIT_S:g} s")
        if meter is not None:
            meter.stop()
    finally:
        if stopped and browser is not None:
            browser.cont()
        if page is not None:
            page.close()
    if run.result is None:
        raise SystemExit(f"the {condition} run failed: {run.error}")
    return run.result.metrics


def lockstep_figures(m: dict[str, Any]) -> dict[str, Any]:
    ticks = round(m["sim_time_s"] / PERIOD_S)
    return {"ticks": ticks, "wall_s": m["wall_time_s"], "ticks_per_s": ticks / m["wall_time_s"],
            "verdict": m["verdict"]}  # fmt: skip


class Meter:
    """CPU seconds of each thread and of the browser from :meth:`start` (the run starts: the
    page, if any, is open) to :meth:`stop` (the run and its feed have ended)."""

    def __init__(self, clock: ThreadClock, browser: Browser) -> None:
        self.clock = clock
        self.browser = browser
        self.figures: dict[str, Any] = {}

    def start(self) -> None:
        self._mark = self.clock.mark()
        self._browser0 = group_cpu(self.browser.proc.pid)
        self._process0 = time.process_time()

    def stop(self) -> None:
        self.figures = {
            "cpu_s": self.clock.since(self._mark),
            "process_cpu_s": round(time.process_time() - self._process0, 3),
            "browser_cpu_s": round(group_cpu(self.browser.proc.pid) - self._browser0, 3),
            "load": os.getloadavg(),
        }


def realtime_figures(m: dict[str, Any]) -> dict[str, Any]:
    timing = m.get("timing") or {}
    p99 = {
        name: ((timing.get(name) or {}).get("period_error_ms") or {}).get("p99")
        for name in ("plant", "firmware", "host")
    }
    known = [v for v in p99.values() if v is not None]
    return {"deadline_misses": m.get("deadline_misses"), "period_error_p99_ms": p99,
            "worst_p99_ms": max(known) if known else None, "verdict": m["verdict"]}  # fmt: skip


def summary(rows: dict[str, list[dict[str, Any]]], key: str) -> dict[str, Any]:
    med = {c: statistics.median(r[key] for r in runs) for c, runs in rows.items() if runs}
    base = med.get("none")
    bare = med.get("bare")
    out: dict[str, Any] = {}
    for c, v in med.items():
        out[c] = {"median": v, "ratio_to_none": (v / base) if base else None, "n": len(rows[c])}
        if bare:
            out[c]["ratio_to_bare"] = v / bare
    return out


def cpu_summary(rows: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Median CPU seconds per 1000 ticks, by thread and the browser's, per condition."""
    out: dict[str, Any] = {}
    for c, runs in rows.items():
        per = [1000.0 / r["ticks"] for r in runs]
        threads = {n: round(statistics.median(r["cpu_s"][n] * k for r, k in zip(runs, per,
                   strict=True)), 4) for n in (*THREADS, "other")}  # fmt: skip
        threads["browser"] = round(statistics.median(
            r["browser_cpu_s"] * k for r, k in zip(runs, per, strict=True)), 4)  # fmt: skip
        out[c] = threads
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--rt-duration", type=float, default=20.0)
    ap.add_argument("--rt-rounds", type=int, default=1, help="0: no real-time runs")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    out = Path(tempfile.mkdtemp(prefix="live-bench-"))
    clock = ThreadClock()
    load_before = os.getloadavg()
    bench = LiveBench(out)
    server = Server(bench)
    result: dict[str, Any] = {"load_before": load_before, "rounds": args.rounds,
                              "ticks": args.ticks, "rt_duration_s": args.rt_duration}  # fmt: skip
    try:
        with sync_playwright() as pw:
            browser = Browser(pw)
            try:
                lock = {c: [] for c in ("bare", "none", "page", "closed", "stalled")}
                req = RunRequest(scenario="paper-tracking", speed="max",
                                 duration_s=args.ticks * PERIOD_S)  # fmt: skip
                for r in range(args.rounds):
                    order = list(lock) if r % 2 == 0 else list(reversed(lock))
                    for c in order:  # every other round in reverse: a drift falls alike
                        meter = Meter(clock, browser)
                        m = one_run(bench, req, c, browser, server.url, meter)
                        fig = {**lockstep_figures(m), **meter.figures}
                        lock[c].append(fig)
                        print(f"lock-step round {r} {c}: {fig['ticks_per_s']:.0f} ticks/s, "
                              f"cpu {fig['cpu_s']}, browser {fig['browser_cpu_s']} s, "
                              f"load {fig['load'][0]:.2f}", file=sys.stderr)  # fmt: skip
                result["lockstep"] = {"runs": lock, "ticks_per_s": summary(lock, "ticks_per_s"),
                                      "cpu_s_per_1000_ticks": cpu_summary(lock)}  # fmt: skip
                rt = {c: [] for c in ("none", "page", "stalled")}
                rreq = RunRequest(scenario="paper-tracking", processes=True,
                                  duration_s=args.rt_duration)  # fmt: skip
                for r in range(args.rt_rounds):
                    for c in rt:
                        fig = realtime_figures(one_run(bench, rreq, c, browser, server.url))
                        rt[c].append(fig)
                        print(f"real-time round {r} {c}: misses {fig['deadline_misses']}, "
                              f"p99 {fig['worst_p99_ms']} ms", file=sys.stderr)  # fmt: skip
                if args.rt_rounds:
                    result["realtime"] = {
                        "runs": rt,
                        "deadline_misses": summary(rt, "deadline_misses"),
                        "worst_period_error_p99_ms": summary(
                            {c: [x for x in v if x["worst_p99_ms"] is not None]
                             for c, v in rt.items()}, "worst_p99_ms"),
                    }  # fmt: skip
            finally:
                browser.close()
    finally:
        bench.close()
        server.close()
        shutil.rmtree(out, ignore_errors=True)
    result["load_after"] = os.getloadavg()
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
