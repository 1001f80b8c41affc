"""Issue 12, finding 8: the node processes of `run --processes` die with their parent.

Probe: SIGKILL of `run --processes` orphaned its nodes; the logger and the bus
server ran on until killed by hand.  Every child now asks the kernel for a
SIGTERM when its parent dies (PR_SET_PDEATHSIG; a parent watch where there is
none) and stops as it would on any SIGTERM (the logger closes its trace).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from host.analysis.trace import read
from host.base.jsonfile import read_json
from tests.helpers.procutil import HANG_S, cli, load_average

pytestmark = [pytest.mark.processes]
START_S = 120.0
"""How long the run gets to have its nodes up and logging (a bound, not a figure)."""


def _children(pid: int) -> set[int]:
    out = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out |= {int(p) for p in text}
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_sigkill_of_run_processes_takes_its_nodes_with_it(tmp_path) -> None:
    out = tmp_path / "run"
    err = tmp_path / "run.err"
    parent = subprocess.Popen(
        cli(
            "run",
            "--processes",
            "--quiet",
            "--no-plots",
            "--duration",
            "30",
            "--out",
            str(out),
        ),
        stdout=subprocess.DEVNULL,
        stderr=err.open("wb"),
    )
    kids: set[int] = set()
    try:
        t0 = time.monotonic()
        deadline = t0 + START_S
        logged = 0
        while time.monotonic() < deadline:  # the five children: server, log, plant, firmware, host
            kids = _children(parent.pid)
            logged = (read_json(out / "nodes" / "log.json") or {}).get("frames", 0)
            if len(kids) >= 5 and logged >= 100:  # the loop is running and being logged
                break
            if parent.poll() is not None:
                break
            time.sleep(0.1)
        if parent.poll() is not None:
            why = err.read_text(errors="replace").strip()
            if "did not start within" not in why:
                pytest.fail(f"the run ended before it was killed: {why}")
        assert len(kids) >= 5 or parent.poll() is not None, kids
        if logged < 100:  # what is tested is the kill, not how fast a busy machine starts
            pytest.skip(
                f"the run had not started its loop after {time.monotonic() - t0:.0f} s "
                f"({len(kids)} children, {logged} frames logged; load average {load_average()})"
            )
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + HANG_S
        while time.monotonic() < deadline and any(_alive(p) for p in kids):
            time.sleep(0.1)
        assert not [p for p in kids if _alive(p)]
        # the logger stopped on SIGTERM: its trace is closed whole, with what it had logged
        assert len(read(out / "trace.blf")) >= 100
    finally:
        if parent.poll() is None:
            kids |= _children(parent.pid)
            parent.kill()
        for p in kids:
            if _alive(p):
                os.kill(p, signal.SIGKILL)


def test_a_node_process_closed_after_its_end_leaves_no_file_open(tmp_path) -> None:
    """Its stdout pipe too (a run left one per node: "unclosed file <_io.BufferedReader>")."""
    import gc
    import sys
    import warnings

    from host.bench.processes import _Child

    child = _Child("node", [sys.executable, "-c", "print('ready')"], {}, tmp_path)
    child.wait_ready(30.0)
    assert child.stop() in (0, -signal.SIGTERM)
    child.close()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        del child
        gc.collect()
    assert not [w for w in caught if issubclass(w.category, ResourceWarning)], caught
