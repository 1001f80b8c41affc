"""What every test shares: the transports, a bus pair, Hypothesis profiles, one Dask cluster,
the compiled plant cached before the first test, and a check that no bus was left open.

Tiers (markers, registered in pyproject.toml): ``pytest -m "not slow"`` is the unit tier;
``slow``, ``processes``, ``realtime``, ``dask``, ``c``, ``socketcan``, ``qemu``, ``browser``
name what a test needs; the socketcan tier skips where there is no vcan0 (everywhere but the
VM that `.ci/run` boots for it).

Hypothesis: the profile comes from ``HYPOTHESIS_PROFILE`` (``dev`` by default, ``ci`` in
.ci/run, ``thorough`` for a long run); a test says how heavy one example is
(:func:`helpers.hyp.heavy`), never how many examples it takes.
"""

from __future__ import annotations

import os
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, settings

from host.interfaces import inprocess

_ROOT = Path(__file__).resolve().parents[1]
# the suite tests the installed package: the checkout's own folder off the import path. A
# pytest-xdist worker (``python -c``) starts with its working directory first on it, and the
# processes it spawns (Dask's workers) inherit that, importing a clean clone's firmware_c/
# without the C built at install
sys.path[:] = [p for p in sys.path if p not in ("", ".") and Path(p).resolve() != _ROOT]

VCAN = "vcan0"
NO_VCAN = "no vcan here (runs in the VM tier)"


def vcan_up(channel: str = VCAN) -> bool:
    """Whether a raw CAN socket can be bound to ``channel`` (a kernel with vcan, the link up)."""
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((channel,))
    except (AttributeError, OSError):  # no AF_CAN in this Python or this kernel, no vcan0
        return False
    return True


TRANSPORTS = ("virtual", "inprocess")
"""python-can's ``virtual`` interface and the project's zero-copy ``inprocess`` one
(host.interfaces.inprocess): a bus-facing test that takes the ``interface`` fixture runs on
both."""

settings.register_profile("dev", max_examples=50, deadline=None)
settings.register_profile(
    "ci",
    max_examples=100,
    deadline=None,
    derandomize=True,  # the same examples on every CI run: a failure reproduces
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("thorough", max_examples=1000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))


@pytest.fixture(scope="session", autouse=True)
def compiled_plant_cached(request: pytest.FixtureRequest) -> None:
    """The compiled plant compiled (or loaded) once, before any test, and its cache marked ready.

    The compile (seconds) happens here, not inside whichever test first builds
    a compiled plant, and tests/sim_bridge/test_plant_compiled.py copies a cache that is
    ready (sim_bridge.compiled.ready).  Not for the socketcan tier alone (`-m
    socketcan`, inside the VM): none of its tests builds a compiled plant.
    """
    if all(item.get_closest_marker("socketcan") for item in request.session.items):
        return
    from sim_bridge.plant import Plant

    Plant(implementation="auto")


@pytest.fixture(autouse=True)
def no_inprocess_bus_left_open(request: pytest.FixtureRequest) -> Iterator[None]:
    """Every ``inprocess`` bus a test opens is shut down by its end (python-can's conftest
    checks its ``virtual`` channels the same way): a leaked bus keeps receiving frames."""
    before = {key: set(map(id, ch.members)) for key, ch in inprocess._channels.items()}
    yield
    leaked = [
        str(key)
        for key, ch in list(inprocess._channels.items())
        if any(id(b) not in before.get(key, set()) for b in ch.members)
    ]
    assert not leaked, f"{request.node.nodeid} left inprocess buses open on {leaked}"


@pytest.fixture(params=TRANSPORTS)
def interface(request: pytest.FixtureRequest) -> str:
    """The python-can interface name of an in-process transport."""
    return str(request.param)


@pytest.fixture
def buses(interface: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two connections to one in-process channel (on each transport)."""
    a = can.Bus(interface=interface, channel="bridge-test", preserve_timestamps=True)
    b = can.Bus(interface=interface, channel="bridge-test", preserve_timestamps=True)
    yield a, b
    a.shutdown()
    b.shutdown()


@pytest.fixture(scope="session")
def dask_scheduler() -> Iterator[str]:
    """The address of one local Dask cluster (2 worker processes on 127.0.0.1) that every
    Dask test of this session shares (``--scheduler ADDRESS``), started once."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    try:
        with Client(cluster) as client:
            client.wait_for_workers(2, timeout=120)
        yield str(cluster.scheduler_address)
    finally:
        cluster.close()


IMPLY_SLOW = ("processes", "realtime", "dask", "socketcan", "qemu", "browser")
"""Markers whose tests are never in the unit tier (they start processes, clusters, VMs, a
browser, or run on the wall clock)."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The markers that imply ``slow`` add it; tests marked ``socketcan`` skip, with one
    reason, where vcan0 is not up: the normal run never boots a VM; `.ci/run` runs the
    tier inside one (.ci/vm/boot)."""
    for item in items:
        if any(item.get_closest_marker(m) for m in IMPLY_SLOW) and not item.get_closest_marker(
            "slow"
        ):
            item.add_marker(pytest.mark.slow)
    if any(item.get_closest_marker("socketcan") for item in items) and not vcan_up():
        skip = pytest.mark.skip(reason=NO_VCAN)
        for item in items:
            if item.get_closest_marker("socketcan"):
                item.add_marker(skip)
