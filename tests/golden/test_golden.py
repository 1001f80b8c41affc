"""The bench's output is the recorded one, on the fast path and on the reference path alike.

``tests/golden/golden.json`` was recorded by ``tests/golden/make_golden.py`` on the
reference path (the pure-Python plant on python-can's ``virtual`` bus); a change meant to
alter traces rewrites it and says why.  Each case runs both paths: their traces are
byte-identical and their metrics equal, to each other and to the recorded ones.  The C
firmware (``--firmware c``, firmware_c/) on the fast path gives the same bytes: the recorded
traces are the Python model's, so this is the C and the model compared over every shipped
scenario, XCP gain pushes included.  The kernel engine (host.bench.kernel, no bus, the C
firmware) gives them too, and equals the bus path on drawn scenarios: it holds the kernel's
twin of the lock-step tick (host/bench/kernel_loop.py) equal to the bus path.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from host.base.errors import PneubenchError
from host.bench import kernel
from host.bench.lockstep import BenchOptions, run
from host.scenarios.scenario import ScenarioError, load, parse
from tests.golden.make_golden import CASES, case_name, run_case
from tests.helpers.hyp import heavy

GOLDEN_DIR = Path(__file__).parent

GOLDEN = json.loads((GOLDEN_DIR / "golden.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize(("scenario", "controller"), CASES, ids=[case_name(s, c) for s, c in CASES])
def test_fast_and_reference_paths_give_the_recorded_trace_and_metrics(
    tmp_path: Path, scenario: str, controller: str
) -> None:
    want = GOLDEN[case_name(scenario, controller)]
    fast = run_case(scenario, controller, tmp_path / "fast", "fast")
    reference = run_case(scenario, controller, tmp_path / "reference", "reference")
    assert fast == reference
    assert fast[1] == want["metrics"]
    assert fast[0] == want["trace_sha256"]


@pytest.mark.c
@pytest.mark.slow
@pytest.mark.parametrize(("scenario", "controller"), CASES, ids=[case_name(s, c) for s, c in CASES])
def test_the_c_firmware_gives_the_recorded_trace_byte_for_byte(
    tmp_path: Path, scenario: str, controller: str
) -> None:
    from tests.helpers.c_twin import need_c

    need_c()
    want = GOLDEN[case_name(scenario, controller)]
    digest, metrics = run_case(scenario, controller, tmp_path / "c", "fast", firmware="c")
    assert digest == want["trace_sha256"]
    assert metrics == want["metrics"]


# ---------------------------------------------------------------------- the kernel engine
# host.bench.kernel_loop writes the lock-step tick a second time (a twin: lockstep.run's
# order, BridgeNode.tick's flow, HostSender.send's frames, the recorder's order); these hold
# it equal to the bus path: the recorded traces, then drawn scenarios against the bus path
# with the C firmware, trace bytes and metrics.

RUNNER_KEYS = ("wall_time_s", "realtime_factor", "engine")
"""Metrics a runner measures or names about itself: the only keys two engines may differ in."""


@pytest.mark.c
@pytest.mark.parametrize(("scenario", "controller"), CASES, ids=[case_name(s, c) for s, c in CASES])
def test_the_kernel_gives_the_recorded_trace_and_metrics(
    tmp_path: Path, scenario: str, controller: str
) -> None:
    from tests.helpers.c_twin import need_c

    need_c()
    want = GOLDEN[case_name(scenario, controller)]
    digest, metrics = run_case(scenario, controller, tmp_path / "k", "kernel", firmware="c")
    assert digest == want["trace_sha256"]
    assert metrics == want["metrics"]


def _both(sc, tmp_path: Path) -> tuple[tuple[bytes, dict] | str, tuple[bytes, dict] | str]:
    """The bus path (C firmware) and the kernel on ``sc``: (trace, metrics) or the error's type."""
    out = []
    for name, runner in (("bus", run), ("kernel", kernel.run)):
        opts = BenchOptions(scenario=sc, out_dir=tmp_path / name, plots=False, firmware="c")
        try:
            res = runner(opts)
        except PneubenchError as exc:  # a plant that cannot be integrated: an error on both
            out.append(type(exc).__name__)
            continue
        assert res.trace_path is not None
        m = {k: v for k, v in res.metrics.items() if k not in RUNNER_KEYS}
        out.append((res.trace_path.read_bytes(), m))
    return out[0], out[1]


def test_the_kernel_equals_the_bus_path_on_every_metric(tmp_path: Path) -> None:
    """Beyond METRIC_KEYS: the nodes' counters, the events, the verdict, the experiment."""
    from tests.helpers.c_twin import need_c

    need_c()
    bus, kern = _both(load("paper-tracking").replace(duration_s=3.0, reference=load(
        "paper-tracking").reference[:300]), tmp_path)  # fmt: skip
    assert kern == bus


GAIN_SPACES = {
    "ilc": {"ilc_m0": (1.0, 200.0), "ilc_m1": (-200.0, 200.0), "ilc_alpha": (0.0, 0.95)},
    "pid": {"pid_kp": (10.0, 3000.0), "pid_ki": (0.0, 3000.0), "pid_kd": (0.0, 50.0),
            "pid_tf": (0.01, 0.5)},
    "it2_fuzzy": {f"it2_{g}": (-60.0, 60.0) for g in ("k1", "k2", "g1", "g2")},
    "ts_observer": {"tso_k1": (-60.0, 60.0), "tso_k2": (-60.0, 60.0), "tso_a": (0.0, 1.0),
                    "tso_b": (0.0, 0.005), "tso_l": (0.0, 1.0)},
    "learning_ilc": {"lilc_lp": (-200.0, 200.0), "lilc_ld": (-200.0, 200.0),
                     "lilc_q": (0.0, 0.99)},
}  # fmt: skip
"""Drawn gains per controller (physical values, the firmware's validation decides)."""


@st.composite
def fault_free_scenarios(draw: st.DrawFn) -> dict:
    """A short scenario as a TOML table: reference, payload, plant, controller and gains."""
    position = st.floats(0.0, 0.2)
    segments = draw(st.lists(st.one_of(
        st.fixed_dictionaries({"hold": position, "for_s": st.floats(0.05, 0.6)}),
        st.fixed_dictionaries({"ramp_to": position, "for_s": st.floats(0.05, 0.6)}),
    ), min_size=1, max_size=3))  # fmt: skip
    cycle_s = sum(round(s["for_s"] / 0.01) for s in segments) * 0.01
    repeat = draw(st.integers(1, 3))
    controller = draw(st.sampled_from(sorted(GAIN_SPACES)))
    gains = {k: draw(st.floats(lo, hi)) for k, (lo, hi) in GAIN_SPACES[controller].items()}
    if controller == "learning_ilc":
        gains["lilc_trial_len"] = round(cycle_s / 0.01)
    times = sorted(set(draw(st.lists(st.floats(0.01, cycle_s * repeat), max_size=2))))
    payload = [[0.0, draw(st.floats(0.0, 30.0))]] + [[t, draw(st.floats(0.0, 30.0))] for t in times]
    plant = {
        "orientation": draw(st.sampled_from(["vertical", "horizontal"])),
        "supply_pressure_pa": draw(st.floats(4e5, 8e5)),
        "initial_position_m": draw(position),
        "initial_p_a_pa": draw(st.floats(1e5, 5e5)),
        "initial_p_b_pa": draw(st.floats(1e5, 5e5)),
        "piston_mass_kg": draw(st.floats(0.5, 3.0)),
        "viscous_damping_n_s_m": draw(st.floats(50.0, 500.0)),
        "spool_time_constant_s": draw(st.sampled_from([0.0, 0.002, 0.008])),
        "sensor_noise_std_m": draw(st.sampled_from([0.0, 2e-6, 5e-5])),
        "sensor_quantum_m": draw(st.sampled_from([0.0, 1e-6, 1e-4])),
        "sensor_delay_periods": draw(st.integers(0, 3)),
        "valve_offset_v": draw(st.sampled_from([0.0, -0.3, 0.25])),
        "noise_seed": draw(st.integers(0, 2**31)),
    }
    return {"name": "drawn", "controller": controller, "reference": segments,
            "repeat": repeat, "start_m": draw(position), "payload": payload, "plant": plant,
            "gains": gains}  # fmt: skip


@pytest.mark.c
@pytest.mark.slow
@heavy
@given(table=fault_free_scenarios())
def test_the_kernel_equals_the_bus_path_on_drawn_scenarios(tmp_path_factory, table: dict) -> None:
    """Drawn gains, payloads, plant parameters (sensor, spool lag, valve offset) and references:
    the kernel's trace is the bus path's byte for byte and every metric is equal."""
    from tests.helpers.c_twin import need_c

    need_c()
    try:
        sc = parse(table)
    except ScenarioError:
        assume(False)  # a set the firmware refuses, a plant the parameters do not allow
    bus, kern = _both(sc, tmp_path_factory.mktemp("drawn"))
    assert kern == bus
