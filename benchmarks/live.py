"""What a live view costs the bench: lock-step speed and real-time timing, with and without a page.

Issue 27 asks that a slow or closed browser cost the bench nothing, measured.  The bench
serves its page as ``pneubench live`` does: the run in this process
(:class:`host.live.session.LiveBench`, its frames forwarded raw), the live view (Bokeh's
server, the feed's decoding, the so-far judge) in a process of its own
(:class:`host.live.viewproc.ViewProcess`).  Runs, one after the other, in rounds (each
round runs every condition once, every other round in reverse order, so that a change of
the machine's load falls on every condition alike):

1. lock-step paper-tracking at ``--speed`` (max unless told) for ``--ticks`` ticks;
   figure: ticks per second of the bench's own wall time (metrics.json's ``wall_time_s``), under
   - ``bare``: the same run with no live view at all (:class:`host.live.runs.LockstepRun`
     alone): the baseline;
   - ``inproc``: the live view as it was before it had a process of its own: the feed's
     decoding and the judge in the bench's process (:class:`LiveBench` without ``remote``;
     no Bokeh server, no page): what the split took out;
   - ``none``: the live view in its own process, no page open;
   - ``page``: a page open in headless Chromium all the run (opened before it starts);
   - ``stalled``: a page open, then the whole browser stopped (SIGSTOP of its process
     group): a client that never reads again; continued after the run;
2. ``--processes`` (one process per node, real time, 1x) for ``--rt-duration`` s, under
   ``none``, ``page`` and ``stalled``; figures: the run's deadline misses and the worst
   node's period error p99 (metrics.json's ``timing``).

Ratios are each condition's median over the rounds against the ``bare`` median of the same
run (and against ``none``).  The load average is recorded before and after, and with each
run.  Each lock-step run also says where the CPU went: seconds of CPU time of each of the
bench's threads (its loop ``live-run``, the forwarding ``live-link``, ``live-commands``, the
in-process feed ``live-feed`` and judge ``live-judge``, the rest summed as ``other``), of the
view's process, and of the whole headless Chromium, over the run.  In the bench's process
every thread holds the same interpreter lock, so the other threads' CPU time is time the
bench's loop could not run; the view's and the browser's compete for the machine's cores.

Usage: python benchmarks/live.py [--rounds 3] [--ticks 20000] [--rt-duration 20] [--rt-rounds 1]
       [--json FILE]
"""

from __future__ import annotations

import argparse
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
from host.live.server import free_port  # noqa: E402
from host.live.session import LiveBench, RunRequest  # noqa: E402
from host.live.viewproc import ViewProcess  # noqa: E402

WAIT_S = 600.0
"""Bounds every wait on a run or a page (a hung bench only)."""
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update"]  # fmt: skip


THREADS = ("live-run", "live-link", "live-commands", "live-feed", "live-judge")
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


def process_cpu(pid: int) -> float:
    """CPU seconds of process ``pid`` and of every thread of it (and the children it reaped)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return sum(int(x) for x in fields[11:15]) / CLK_TCK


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


class Benches:
    """The benches the conditions run on: the one with its view in a process of its own (and
    that view's URL), and one with the view's feed and judge in this process (``inproc``)."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.remote = LiveBench(out / "remote", remote=True)
        self.inproc = LiveBench(out / "inproc")
        self.view = ViewProcess(self.remote, 0)
        self.url = self.view.url

    def close(self) -> None:
        self.remote.close()
        self.inproc.close()
        self.view.close()


def one_run(benches: Benches, req: RunRequest, condition: str, browser: Browser | None,
            meter: Meter | None = None) -> dict[str, Any]:  # fmt: skip
    """One run under ``condition``; its metrics.json.

    The page is opened (and, ``stalled``, the browser stopped) before the run starts, so
    that the whole run is under the condition; an open page follows each new run."""
    if condition == "bare":
        return bare_run(req, benches.out / f"bare-{time.monotonic_ns()}", meter)
    bench = benches.inproc if condition == "inproc" else benches.remote
    page = None
    stopped = False
    try:
        if condition in ("page", "stalled"):
            assert browser is not None
            page = browser.open(benches.url)
            if condition == "stalled":
                browser.stop()
                stopped = True
        if meter is not None:
            meter.start()
        run = bench.start(req)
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
    """CPU seconds of each of the bench's threads, of the view's process and of the browser,
    from :meth:`start` (the run starts: the page, if any, is open) to :meth:`stop` (the run
    has ended and its last frames were forwarded)."""

    def __init__(self, clock: ThreadClock, browser: Browser, view_pid: int) -> None:
        self.clock = clock
        self.browser = browser
        self.view_pid = view_pid
        self.figures: dict[str, Any] = {}

    def start(self) -> None:
        self._mark = self.clock.mark()
        self._browser0 = group_cpu(self.browser.proc.pid)
        self._view0 = process_cpu(self.view_pid)
        self._process0 = time.process_time()

    def stop(self) -> None:
        self.figures = {
            "cpu_s": self.clock.since(self._mark),
            "process_cpu_s": round(time.process_time() - self._process0, 3),
            "view_cpu_s": round(process_cpu(self.view_pid) - self._view0, 3),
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
        vals = [r[key] for r in rows[c]]
        out[c] = {"median": v, "ratio_to_none": (v / base) if base else None, "n": len(vals),
                  "min": min(vals), "max": max(vals)}  # fmt: skip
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
        for key, name in (("view_cpu_s", "view process"), ("browser_cpu_s", "browser")):
            threads[name] = round(statistics.median(
                r[key] * k for r, k in zip(runs, per, strict=True)), 4)  # fmt: skip
        out[c] = threads
    return out


def lockstep_rounds(benches: Benches, browser: Browser, clock: ThreadClock,
                    args: argparse.Namespace) -> dict[str, Any]:  # fmt: skip
    lock: dict[str, list[dict[str, Any]]] = {c: [] for c in LOCKSTEP_CONDITIONS}
    req = RunRequest(scenario="paper-tracking", speed=args.speed, duration_s=args.ticks * PERIOD_S)
    for r in range(args.rounds):
        order = list(lock) if r % 2 == 0 else list(reversed(lock))
        for c in order:  # every other round in reverse: a drift falls alike
            meter = Meter(clock, browser, benches.view.proc.pid or 0)
            m = one_run(benches, req, c, browser, meter)
            fig = {**lockstep_figures(m), **meter.figures}
            lock[c].append(fig)
            print(f"lock-step round {r} {c}: {fig['ticks_per_s']:.0f} ticks/s, "
                  f"cpu {fig['cpu_s']}, view {fig['view_cpu_s']} s, "
                  f"browser {fig['browser_cpu_s']} s, load {fig['load'][0]:.2f}",
                  file=sys.stderr)  # fmt: skip
    return {"runs": lock, "ticks_per_s": summary(lock, "ticks_per_s"),
            "cpu_s_per_1000_ticks": cpu_summary(lock)}  # fmt: skip


def realtime_rounds(benches: Benches, browser: Browser, args: argparse.Namespace) -> dict[str, Any]:
    rt: dict[str, list[dict[str, Any]]] = {c: [] for c in ("none", "page", "stalled")}
    rreq = RunRequest(scenario="paper-tracking", processes=True, duration_s=args.rt_duration)
    for r in range(args.rt_rounds):
        for c in rt:
            fig = realtime_figures(one_run(benches, rreq, c, browser))
            fig["load"] = os.getloadavg()
            rt[c].append(fig)
            print(f"real-time round {r} {c}: misses {fig['deadline_misses']}, "
                  f"p99 {fig['worst_p99_ms']} ms, load {fig['load'][0]:.2f}",
                  file=sys.stderr)  # fmt: skip
    return {
        "runs": rt,
        "deadline_misses": summary(rt, "deadline_misses"),
        "worst_period_error_p99_ms": summary(
            {c: [x for x in v if x["worst_p99_ms"] is not None] for c, v in rt.items()},
            "worst_p99_ms"),
    }  # fmt: skip


LOCKSTEP_CONDITIONS = ("bare", "inproc", "none", "page", "stalled")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument(
        "--speed",
        default="max",
        help="the lock-step runs' pace (max, 10x, 1x): paced, a "
        "page that costs the bench nothing leaves ticks/s at the pace",
    )
    ap.add_argument("--rt-duration", type=float, default=20.0)
    ap.add_argument("--rt-rounds", type=int, default=1, help="0: no real-time runs")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright  # deferred: the benchmark's alone

    out = Path(tempfile.mkdtemp(prefix="live-bench-"))
    clock = ThreadClock()
    result: dict[str, Any] = {"load_before": os.getloadavg(), "rounds": args.rounds,
                              "ticks": args.ticks, "speed": args.speed,
                              "rt_duration_s": args.rt_duration,
                              "cpus": os.cpu_count()}  # fmt: skip
    benches = Benches(out)
    try:
        with sync_playwright() as pw:
            browser = Browser(pw)
            try:
                result["lockstep"] = lockstep_rounds(benches, browser, clock, args)
                if args.rt_rounds:
                    result["realtime"] = realtime_rounds(benches, browser, args)
            finally:
                browser.close()
    finally:
        benches.close()
        shutil.rmtree(out, ignore_errors=True)
    result["load_after"] = os.getloadavg()
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
