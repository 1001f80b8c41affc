"""The fault layer's surface: fault specs, the `faulty` interface through python-can, the CLI."""

from __future__ import annotations

import json
import random

import can
import pytest

from host.commands.cli import main
from host.interfaces.faultspec import FaultSpecError, parse
from host.interfaces.faulty import FaultyBus


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("nope", "unknown fault"),
        ("drop:p=2", "drop'.p"),
        ("drop:q=1", "unknown parameter 'q'"),
        ("drop:ids=0x900", "11-bit"),
        ("drop:from=5,to=1", "from < to"),
        ("malformed:kind=huge", "kind"),
        ("bitflip:bits=1.5", "whole number"),
        ("drop:node=host", "the host's receiving connection"),
        ("drop:p", "key=value"),
    ],
)
def test_a_bad_fault_names_what_is_wrong(text: str, where: str) -> None:
    with pytest.raises(FaultSpecError, match=where):
        parse(text)


def test_at_n_windows_leave_room_to_recover() -> None:
    spec = parse("silent:node=plant,at=100,for=0.05")
    windows = spec.windows(60.0, random.Random(1))
    assert len(windows) == 100
    gaps = [start - end for (_, end), (start, _) in zip(windows, windows[1:], strict=False)]
    assert min(gaps) >= 0.6 / 2 - 0.05 - 1e-9  # each in the first half of its 0.6 s slot


def test_the_faulty_interface_comes_from_python_cans_configuration(monkeypatch) -> None:
    """`-i faulty` is a python-can interface: CAN_CONFIG (or ~/.canrc) can name it."""
    from host.interfaces.busopts import open_bus

    monkeypatch.setenv(
        "CAN_CONFIG",
        json.dumps(
            {
                "interface": "faulty",
                "inner_interface": "virtual",
                "channel": "fx-config",
                "faults": "drop:p=1,ids=0x100",
                "seed": 1,
            }
        ),
    )
    for key in ("CAN_INTERFACE", "CAN_CHANNEL"):
        monkeypatch.delenv(key, raising=False)
    sender = can.Bus(interface="virtual", channel="fx-config")
    bus = open_bus(None)
    try:
        assert isinstance(bus, FaultyBus)
        for cid in (0x100, 0x120):
            sender.send(can.Message(arbitration_id=cid, data=b"\0", is_extended_id=False))
        got = [m.arbitration_id for m in iter(lambda: bus.recv(timeout=0), None)]
        assert got == [0x120]
        assert bus.log[0]["injected"] == {"dropped": 1}
    finally:
        bus.shutdown()
        sender.shutdown()


def test_pneubench_faults_runs_both_and_reports(tmp_path, capsys) -> None:
    out = tmp_path / "f"
    args = ["faults", "--duration", "2", "--fault", "drop:p=0.5,ids=0x100", "--out", str(out)]
    assert main([*args, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert (out / "faults.json").exists() and (out / "faults.png").exists()
    assert (out / "clean" / "trace.blf").exists() and (out / "faulted" / "trace.blf").exists()
    (entry,) = report["injected"].values()
    assert entry["injected"]["dropped"] > 50
    assert report["detected"]["firmware"]["timeouts"] == report["safe"]["entries"] > 0
    assert report["stale_ticks"] == 0


@pytest.mark.parametrize(
    "args",
    [
        ["faults"],  # no fault at all
        ["faults", "--fault", "drop:p=-1"],
        ["faults", "--fault", "nonsense"],
        ["run", "--processes", "--scenario", "SCEN"],  # a scenario with faults, across processes
    ],
)
def test_faults_command_errors_are_one_line(tmp_path, capsys, args) -> None:
    scen = tmp_path / "s.toml"
    scen.write_text('name = "s"\n[[reference]]\nhold = 0.1\nfor_s = 1\n[[fault]]\nname = "drop"\n')
    args = [a.replace("SCEN", str(scen)) for a in args]
    assert main([*args, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")


def test_a_faulted_runs_metrics_follow_the_schema(tmp_path) -> None:
    import jsonschema

    from host.analysis.results import SCHEMA_PATH

    out = tmp_path / "f"
    assert (
        main(
            [
                "faults",
                "--duration",
                "1",
                "--fault",
                "flood:rate=3",
                "--out",
                str(out),
                "--quiet",
                "--no-plots",
            ]
        )
        == 0
    )
    schema = json.loads(SCHEMA_PATH.read_text())
    metrics = json.loads((out / "faulted" / "metrics.json").read_text())
    jsonschema.validate(metrics, schema)
    assert metrics["faults"]["faults"]


def test_pneubench_faults_on_the_c_firmware_gives_the_python_firmwares_runs(tmp_path) -> None:
    """`--firmware c`: the same seeded faults hit the C firmware, and every frame of both runs
    (clean and faulted) is the one the Python firmware's runs had, so are the findings."""
    from tests.helpers.c_twin import need_c

    need_c()
    faults = ["drop:p=0.2,burst=2", "bitflip:p=0.05", "replay:p=0.1", "delay:p=0.1"]
    faults += ["duplicate:p=0.1", "reorder:p=0.1", "malformed:rate=1,kind=fd", "flood:rate=3"]
    reports, frames = {}, {}
    for firmware in ("python", "c"):
        out = tmp_path / firmware
        args = ["faults", "--duration", "3", "--firmware", firmware, "--out", str(out)]
        args += [a for f in faults for a in ("--fault", f)]
        assert main([*args, "--seed", "7", "--quiet", "--no-plots"]) == 0
        reports[firmware] = json.loads((out / "faults.json").read_text())
        frames[firmware] = [
            [(m.arbitration_id, bytes(m.data)) for m in can.BLFReader(out / run / "trace.blf")]
            for run in ("clean", "faulted")
        ]
    assert reports["c"].pop("firmware") == "c" and reports["python"].pop("firmware") == "python"
    assert frames["c"] == frames["python"]
    for key in ("injected", "detected", "safe", "stale_ticks"):
        assert reports["c"][key] == reports["python"][key], key
    assert reports["c"]["safe"]["entries"] > 0 and reports["c"]["detected"]["firmware"]
