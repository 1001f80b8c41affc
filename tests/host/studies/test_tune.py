"""``pneubench tune`` and ``sweep``: gains found by simulation and checked for robustness, on Dask.

The runs are short (a 2 s step scenario) and the budgets small, so that the
optimiser's machinery, the engine (a LocalCluster, and a real ``dask
scheduler`` with two ``dask worker`` processes on 127.0.0.1) and the outputs
are all exercised within seconds.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from host.commands.cli import main
from tests.helpers.firmware import TickingFirmware
from tests.helpers.procutil import Procs, cli

HANG_S = 180.0
STEP = """
name = "short-step"
controller = "pid"
duration_s = 2.0
payload = [[0.0, 10.0]]
[[reference]]
hold = 0.0
for_s = 0.3
[[reference]]
hold = 0.1
for_s = 1.7
[plant]
orientation = "vertical"
"""
TUNE = [
    "--budget",
    "16",
    "--popsize",
    "4",
    "--params",
    "pid_kp=50:800",
    "--params",
    "pid_ki=0:300",
    "--quiet",
]


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("tune") / "short-step.toml"
    path.write_text(STEP)
    return path


def _tune(scenario: Path, out: Path, *extra: str) -> dict:
    assert main(["tune", "--scenario", str(scenario), *TUNE, "--out", str(out), *extra]) == 0
    return json.loads((out / "tune.json").read_text())


@pytest.fixture(scope="module")
def local_tune(scenario: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    return _tune(scenario, tmp_path_factory.mktemp("local"), "--workers", "2", "--seed", "3")


@pytest.mark.dask
@pytest.mark.slow
def test_a_tune_improves_on_the_starting_gains(local_tune: dict) -> None:
    assert local_tune["best"]["cost"] < local_tune["start"]["cost"]
    assert local_tune["evaluations_run"] >= 8 and len(local_tune["evaluations"]) <= 16
    components = local_tune["best"]["components"]
    assert set(components) == {"ise", "overshoot", "settling", "unheld", "saturation", "unclean"}
    assert local_tune["best"]["cost"] == pytest.approx(sum(components.values()))


@pytest.mark.dask
def test_the_tuned_set_gives_the_same_metrics_in_pneubench_run(
    local_tune: dict, scenario: Path, tmp_path: Path
) -> None:
    out = Path(local_tune["out"])
    assert main(
        [
            "run",
            "--scenario",
            str(scenario),
            "--gains",
            str(out / "best-gains.json"),
            "--out",
            str(tmp_path),
            "--quiet",
            "--no-plots",
        ]
    ) in (0, 1)
    ran = json.loads((tmp_path / "metrics.json").read_text())
    tuned = local_tune["best"]["metrics"]
    for key in (
        "ise_m2s",
        "rise_time_s",
        "overshoot_pct",
        "settling_time_s",
        "max_abs_error_m",
        "within_2mm",
        "valve_at_limit_s",
    ):
        assert ran[key] == tuned[key], key
    block = (out / "best-gains.toml").read_text()
    assert block.startswith("[gains]\npid_kp = ") and "pid_ki = " in block
    for name in ("convergence.png", "pareto.png", "comparison.png", "best/tracking.png"):
        assert (out / name).stat().st_size > 5_000, name


@pytest.mark.dask
@pytest.mark.slow
def test_the_same_seed_gives_the_same_result_with_one_worker(
    local_tune: dict, scenario: Path, tmp_path: Path
) -> None:
    again = _tune(scenario, tmp_path, "--workers", "1", "--seed", "3")
    assert again["best"]["gains_raw"] == local_tune["best"]["gains_raw"]
    assert [e["cost"] for e in again["evaluations"]] == [
        e["cost"] for e in local_tune["evaluations"]
    ]


@pytest.mark.dask
@pytest.mark.slow
def test_refused_candidates_never_run(scenario: Path, tmp_path: Path, dask_scheduler: str) -> None:
    # ILC gains above the saturation bound (60 V/m for 12 V over the stroke) are refused
    report = json.loads((_tune_ilc(scenario, tmp_path, dask_scheduler) / "tune.json").read_text())
    refused = [e for e in report["evaluations"] if "refused" in e]
    assert refused and report["refused"] == len(refused)
    assert all("metrics" not in e and "saturation" in e["refused"] for e in refused)
    assert report["evaluations_run"] == len(
        {tuple(e["gains_raw"].values()) for e in report["evaluations"] if "metrics" in e}
    )


def _tune_ilc(scenario: Path, out: Path, scheduler: str) -> Path:
    assert (
        main(
            [
                "tune",
                "--scenario",
                str(scenario),
                "--controller",
                "ilc",
                "--budget",
                "12",
                "--popsize",
                "6",
                "--params",
                "ilc_m0=20:200",
                "--scheduler",
                scheduler,
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


def test_bad_options_are_one_line_and_run_nothing(capsys, tmp_path: Path) -> None:
    for args, text in (
        (["--params", "pid_kp=5"], "NAME=LO:HI"),
        (["--params", "nosuch=1:2"], "unknown parameter"),
        (["--params", "pid_kp=-5:10"], "leaves the table's range"),
        (["--controller", "learning_ilc"], "no default parameters"),
        (["--push=--no-such-option"], "--push"),
        (["--workers", "0"], "argument --workers"),
    ):
        assert main(["tune", *args, "--out", str(tmp_path), "--quiet"]) == 2, args
        assert text in capsys.readouterr().err, args
    assert not (tmp_path / "tune.json").exists()


# -- a real Dask cluster: dask scheduler + two dask worker processes on 127.0.0.1 ------------


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    procs = Procs()
    try:
        info = tmp_path / "scheduler.json"
        procs.start(
            "scheduler",
            [
                sys.executable,
                "-P",  # the installed package, not the checkout's folder
                "-m",
                "distributed.cli.dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(info),
            ],
        )
        for i in range(2):
            procs.start(
                f"worker{i}",
                [
                    sys.executable,
                    "-P",
                    "-m",
                    "distributed.cli.dask_worker",
                    "--scheduler-file",
                    str(info),
                    "--nthreads",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                ],
            )
        import time

        from distributed import Client

        deadline = time.monotonic() + HANG_S
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.05)  # waiting for the scheduler's file (an event), not timing
        with Client(scheduler_file=str(info), timeout=HANG_S) as client:
            client.wait_for_workers(2, timeout=HANG_S)
            address = client.scheduler.address
        assert address.startswith("tcp://127.0.0.1:")
        yield address
    finally:
        procs.close()


@pytest.mark.dask
@pytest.mark.slow
def test_a_tune_on_a_dask_cluster_equals_the_local_one(
    dask_cluster: str, local_tune: dict, scenario: Path, tmp_path: Path
) -> None:
    report = _tune(scenario, tmp_path, "--scheduler", dask_cluster, "--seed", "3")
    assert report["engine"].startswith("cluster at tcp://127.0.0.1:")
    assert report["engine"].endswith(", 2 workers")
    assert report["best"]["gains_raw"] == local_tune["best"]["gains_raw"]
    assert report["best"]["metrics"] == local_tune["best"]["metrics"]


# -- sweep ----------------------------------------------------------------------------------------


@pytest.mark.dask
@pytest.mark.slow
def test_a_sweep_reports_distributions_and_its_worst_case_reproduces(
    scenario: Path, tmp_path: Path, dask_scheduler: str
) -> None:
    out = tmp_path / "sweep"
    r = subprocess.run(
        cli(
            "sweep",
            "--scenario",
            str(scenario),
            "--vary",
            "payload=5:15",
            "--vary",
            "supply_pressure_pa=6.3e5:7.7e5",
            "--samples",
            "8",
            "--scheduler",
            dask_scheduler,
            "--out",
            str(out),
        ),
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert r.returncode == 0, r.stderr
    report = json.loads((out / "sweep.json").read_text())
    assert report["runs"] == 8 and len(report["points"]) == 8
    assert 0.0 <= report["within_2mm_fraction"] <= 1.0
    assert set(report["distribution"]["ise_m2s"]) >= {"p5", "p50", "p95", "max"}
    payloads = [p["point"]["payload"] for p in report["points"]]
    assert min(payloads) >= 5 and max(payloads) <= 15 and len(set(payloads)) == 8
    command = report["worst"]["command"]
    assert command in r.stdout
    again = tmp_path / "again"
    rr = subprocess.run(
        cli(*command.split()[1:], "--out", str(again), "--quiet", "--no-plots"),
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert rr.returncode in (0, 1), rr.stderr
    ran = json.loads((again / "metrics.json").read_text())
    for key in ("ise_m2s", "max_abs_error_m", "within_2mm", "overshoot_pct"):
        assert ran[key] == report["worst"]["metrics"][key], key
    assert (out / "sweep.png").stat().st_size > 5_000


def test_sweep_refuses_an_unknown_parameter(capsys) -> None:
    assert main(["sweep", "--vary", "stiffness=1:2", "--quiet"]) == 2
    assert "not a plant parameter" in capsys.readouterr().err


# -- --push: the best set written to a live firmware, verified ---------------------------------


@pytest.mark.dask
@pytest.mark.slow
def test_push_writes_the_best_set_to_a_live_firmware(
    scenario: Path, tmp_path: Path, capsys, dask_scheduler: str
) -> None:
    with TickingFirmware("virtual", "tune-push") as firmware:
        out = tmp_path / "push"
        assert (
            main(
                [
                    "tune",
                    "--scenario",
                    str(scenario),
                    *TUNE,
                    "--scheduler",
                    dask_scheduler,
                    "--out",
                    str(out),
                    "--push",
                    "-i virtual -c tune-push",
                ]
            )
            == 0
        )
        best = json.loads((out / "tune.json").read_text())["best"]["gains_raw"]
        active = firmware.cal.active()
        assert {k: getattr(active, k) for k in best} == best
    assert "(verified)" in capsys.readouterr().out
