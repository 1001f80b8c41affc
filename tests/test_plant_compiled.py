"""The compiled plant (sim_bridge.compiled) is the pure-Python one, faster; without numba, pure.

Every physics test of tests/test_plant.py runs on both implementations (its
autouse fixture); this file holds the two against each other, and checks the
fallback and the compile cache.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim_bridge import compiled
from sim_bridge.compiled import CompileUnavailable
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant

NM = 1e-9
ROOT = Path(__file__).resolve().parents[1]

segments = st.lists(
    st.tuples(
        st.floats(-14.0, 14.0, allow_nan=False),  # beyond the valve's +-12 V too
        st.integers(1, 30),  # periods held
        st.floats(0.0, 25.0, allow_nan=False),  # payload (kg)
    ),
    min_size=1,
    max_size=10,
)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments, st.sampled_from(["vertical", "horizontal"]), st.sampled_from(["bs32", "dp54"]))
def test_compiled_equals_pure_within_1nm_per_period(seq, orientation, method) -> None:
    params = PlantParams(orientation=orientation)
    pure = Plant(params, method=method, implementation="pure")
    fast = Plant(params, method=method, implementation="compiled")
    for volts, periods, payload in seq:
        for _ in range(periods):
            a = pure.step(volts, payload)
            b = fast.step(volts, payload)
            assert abs(a.position_m - b.position_m) <= NM
            assert a.hard_stop_contact == b.hard_stop_contact
    assert pure.state == pytest.approx(fast.state, rel=1e-9, abs=1e-12)
    assert (pure.steps_accepted, pure.steps_rejected) == (fast.steps_accepted, fast.steps_rejected)


def test_spool_lag_and_mid_stroke_start_agree_too() -> None:
    params = PlantParams(
        spool_time_constant_s=0.01, initial_position_m=0.1, initial_p_a_pa=4e5, initial_p_b_pa=3e5
    )
    pure, fast = Plant(params), Plant(params, implementation="compiled")
    volts = [6.0] * 40 + [-12.0] * 60 + [0.2] * 20 + [12.0] * 80
    assert [pure.step(v) for v in volts] == [fast.step(v) for v in volts]


def test_auto_runs_compiled_where_numba_runs() -> None:
    plant = Plant(implementation="auto")
    assert (plant.implementation, plant.implementation_note) == ("compiled", None)


def test_without_numba_auto_falls_back_to_pure_and_says_why(monkeypatch) -> None:
    def unavailable(method: str) -> None:
        raise CompileUnavailable("numba is not usable: ImportError: no numba here")

    monkeypatch.setattr(compiled, "load", unavailable)
    plant = Plant(implementation="auto")
    assert plant.implementation == "pure"
    assert plant.implementation_note == "numba is not usable: ImportError: no numba here"
    with pytest.raises(CompileUnavailable, match="no numba here"):
        Plant(implementation="compiled")


def test_load_names_the_reason_when_numba_cannot_be_imported(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "numba", None)  # makes `import numba` raise ImportError
    reason = "^numba is not usable: (ModuleNotFound|Import)Error"
    with pytest.raises(CompileUnavailable, match=reason):
        compiled.load.__wrapped__("bs32")


def test_unknown_implementation_is_rejected() -> None:
    with pytest.raises(ValueError, match="implementation must be one of"):
        Plant(implementation="cython")


def test_the_cache_directory_follows_the_compiled_sources(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    first = compiled.cache_dir()
    assert first.parent == tmp_path / "pneubench" and first.name.startswith("numba-")
    source = Path(compiled.__file__).read_bytes()
    real_read = Path.read_bytes

    def edited(self: Path) -> bytes:
        data = real_read(self)
        return data + b"# edited" if data == source else data

    monkeypatch.setattr(Path, "read_bytes", edited)
    assert compiled.cache_dir() != first


def test_a_run_without_numba_says_so_in_one_line(tmp_path) -> None:
    fake = tmp_path / "site"
    (fake / "numba").mkdir(parents=True)
    (fake / "numba" / "__init__.py").write_text("raise ImportError('numba removed for this test')")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(fake), str(ROOT)])}
    out = subprocess.run(
        [sys.executable, "-m", "host.cli", "run", "--duration", "1", "--no-plots",
         "--out", str(tmp_path / "run")],
        capture_output=True, text=True, env=env, timeout=120, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stderr.splitlines() if line.startswith("plant:")]
    assert lines == ["plant: pure Python (numba is not usable: ImportError: numba removed for "
                     "this test)"]  # fmt: skip
