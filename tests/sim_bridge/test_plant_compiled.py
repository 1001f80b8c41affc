"""The compiled plant (sim_bridge.compiled) is the pure-Python one, faster; without numba, pure.

Every physics test of tests/sim_bridge/test_plant.py runs on both implementations (its
autouse fixture); this file holds the two against each other, and checks the
fallback and the compile cache.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim_bridge import compiled
from sim_bridge.compiled import CompileUnavailable
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant
from tests.helpers.hyp import heavy
from tests.helpers.verdicts import status_of

NM = 1e-9
ROOT = Path(__file__).resolve().parents[2]
SESSION_CACHE = compiled.cache_dir()
"""The suite's numba cache (conftest's compiled_plant_cached fills it)."""

segments = st.lists(
    st.tuples(
        st.floats(-14.0, 14.0, allow_nan=False),  # beyond the valve's +-12 V too
        st.integers(1, 30),  # periods held
        st.floats(0.0, 25.0, allow_nan=False),  # payload (kg)
    ),
    min_size=1,
    max_size=10,
)


@pytest.mark.slow
@heavy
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
        compiled.functions.__wrapped__("bs32")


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


@pytest.mark.slow
def test_a_run_without_numba_says_so_in_one_line(tmp_path) -> None:
    """A short run needs no numba (it runs pure, silently); one that asks for it is told."""
    fake = tmp_path / "site"
    (fake / "numba").mkdir(parents=True)
    (fake / "numba" / "__init__.py").write_text("raise ImportError('numba removed for this test')")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(fake), str(ROOT)])}

    def run(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "host", "run", "--duration", "1", "--no-plots",
             "--out", str(tmp_path / "run"), *extra],
            capture_output=True, text=True, env=env, timeout=120, check=False,
        )  # fmt: skip

    out = run()
    assert out.returncode == status_of(tmp_path / "run" / "metrics.json"), out.stderr
    assert [line for line in out.stderr.splitlines() if line.startswith("plant:")] == []
    out = run("--plant", "compiled")
    assert out.returncode == 2
    assert out.stderr.splitlines() == [
        "error: --plant compiled: numba is not usable: ImportError: numba removed for this test; "
        "--plant auto or pure runs the pure plant"
    ]


# ---------------------------------------------------------------------- the cache before the run
@pytest.fixture
def empty_cache(monkeypatch, tmp_path) -> Path:
    """A numba cache directory of its own, with nothing compiled in it."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    return compiled.cache_dir()


def test_an_empty_cache_runs_pure_and_compiles_in_the_background(empty_cache) -> None:
    started: list[str] = []
    choice, note = compiled.choose("bs32", start=lambda m: started.append(m) or 4242)
    assert choice == "pure" and started == ["bs32"]
    assert "compiling it in the background for the next runs, pid 4242" in note
    assert str(compiled.log_file("bs32")) in note


def test_a_plant_that_ran_compiled_marks_its_cache_ready(empty_cache) -> None:
    Plant(implementation="compiled")  # this process has it loaded: no compile, the mark only
    assert compiled.ready("bs32") and not compiled.ready("dp54")
    assert compiled.choose("bs32", start=pytest.fail) == ("compiled", "")


def test_a_compile_under_way_is_not_started_twice(empty_cache) -> None:
    import fcntl

    empty_cache.mkdir(parents=True)
    with open(empty_cache / "compile.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        lock.write("31337")
        lock.flush()
        assert compiled.compiling() == 31337
        assert compiled.choose("bs32", start=pytest.fail) == (
            "pure",
            "its compiled code is not cached yet; pid 31337 is compiling it",
        )
        assert compiled.warm("bs32") == 0  # the lock is taken: it leaves at once
        assert compiled.compiling() == 31337  # and leaves the holder's pid alone
        assert compiled.compile_in_background("bs32") is None
        assert not compiled.ready("bs32")
    assert compiled.compiling() is None  # fmt: skip


def test_a_failed_compile_is_reported_not_retried(empty_cache) -> None:
    empty_cache.mkdir(parents=True)
    (empty_cache / "failed-bs32").write_text("numba could not compile the plant: boom\n")
    choice, note = compiled.choose("bs32", start=pytest.fail)
    assert choice == "pure" and note.startswith("numba could not compile the plant: boom (")


@pytest.mark.slow
def test_the_background_compile_fills_the_cache(empty_cache) -> None:
    """A real child process: it loads a copy of this session's cache and marks it ready."""
    import shutil

    shutil.copytree(SESSION_CACHE, empty_cache, ignore=shutil.ignore_patterns("ready-*", "*.lock"))
    assert not compiled.ready("bs32")
    pid = compiled.compile_in_background("bs32")
    assert pid is not None
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, compiled.log_file("bs32").read_text()
    assert compiled.ready("bs32") and compiled.compiling() is None


def test_a_short_run_takes_the_pure_plant_cache_or_not(empty_cache) -> None:
    Plant(implementation="compiled")  # marks the test's cache ready
    assert compiled.ready("bs32")
    short = compiled.WORTH_TICKS - 1
    assert compiled.choose("bs32", ticks=short, start=pytest.fail) == ("pure", "")
    assert compiled.choose("bs32", ticks=short + 1, start=pytest.fail) == ("compiled", "")


def _cli_run(tmp_path: Path, capsys) -> tuple[list[str], str]:
    """``pneubench run`` of one second: its ``plant:`` lines and the plant that ran."""
    import json

    from host.commands.cli import main

    out = tmp_path / "run"
    rc = main(["run", "--duration", "1", "--no-plots", "--quiet", "--out", str(out)])
    assert rc == status_of(out / "metrics.json")
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("plant:")]
    metrics = json.loads((out / "metrics.json").read_text())
    return lines, metrics["nodes"]["plant"]["implementation"]


def test_a_cli_run_too_short_to_repay_numba_runs_pure_silently(empty_cache, tmp_path, capsys):
    Plant(implementation="compiled")  # the cache is ready: the length decides
    assert _cli_run(tmp_path, capsys) == ([], "pure")


def test_a_cli_run_on_an_empty_cache_runs_pure_and_says_so(
    empty_cache, monkeypatch, tmp_path, capsys
) -> None:
    started: list[str] = []
    monkeypatch.setattr(compiled, "compile_in_background", lambda m: started.append(m) or 4242)
    monkeypatch.setattr(compiled, "WORTH_TICKS", 50)  # one second, 100 ticks: worth it here
    lines, implementation = _cli_run(tmp_path, capsys)
    assert implementation == "pure" and started == ["bs32"] and len(lines) == 1
    assert lines[0].startswith("plant: pure Python (its compiled code is not cached yet: compil")
    Plant(implementation="compiled")  # now the cache is ready
    assert _cli_run(tmp_path, capsys) == ([], "compiled")


def test_a_cache_that_cannot_be_written_compiles_in_the_run(empty_cache, monkeypatch) -> None:
    """No background compile that could keep nothing: the run compiles for itself, as before."""
    monkeypatch.setattr(compiled, "_writable", lambda path: False)
    assert compiled.choose("bs32", start=pytest.fail) == ("compiled", "")
