"""The bench file: what a firmware team writes to say which device is tested on which bench."""

from __future__ import annotations

from pathlib import Path

import pytest

from host.benchtest import benchfile
from host.benchtest.benchfile import BenchFileError, load, loads


def _load(text: str, tmp_path: Path | None = None) -> benchfile.BenchSpec:
    path = (tmp_path or Path("/nonexistent")) / "bench.toml"
    return loads(text.encode(), path=path)


@pytest.mark.parametrize("name", ["model", "c", "process", "external"])
def test_every_shipped_bench_file_loads(name: str) -> None:
    spec = load(name)
    assert spec.device.firmware == name
    assert spec.path is not None and spec.path.name == f"{name}.toml"


def test_the_defaults_are_a_lockstep_model_with_the_bench_s_plant() -> None:
    spec = _load('[device]\nfirmware = "model"\n')
    assert (spec.clock, spec.plant, spec.bus, spec.gains) == ("lockstep", "bench", {}, {})
    assert spec.plant_params["orientation"] == "vertical"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[device]\nfirmwar = "model"\n', "unknown key 'firmwar'; did you mean 'firmware'"),
        ('[device]\nfirmware = "modle"\n', "[device].firmware: one of model, c, process"),
        ("[device]\nfirmware = 3\n", "[device].firmware: one of"),
        ("[device]\n", "[device].firmware: missing"),
        ('devise = 1\n[device]\nfirmware = "model"\n', "unknown key 'devise'; did you mean"),
        ('[device]\nfirmware = "model"\n[clock]\nmode = "fast"\n', "[clock].mode: one of"),
        ('[device]\nfirmware = "model"\nready_timeout_s = "1"\n', "expected a number of seconds"),
        ('[device]\nfirmware = "model"\n[bus]\ninterface = "virtual"\n', "only for firmware = "),
        (
            '[device]\nfirmware = "external"\n[bus]\ninterface = "socketcn"\n',
            "did you mean socketcan",
        ),
        ('[device]\nfirmware = "external"\n[bus]\ninterface = "x"\nbitrate = "fast"\n', "no 'x'"),
        ('[device]\nfirmware = "model"\n[plant]\nrun = "none"\n', "for firmware = external only"),
        ('[device]\nfirmware = "model"\n[plant]\norientation = "sideways"\n', "[plant]"),
        ('[device]\nfirmware = "model"\n[gains]\nilc_m0 = 70\n', "would refuse this set"),
        ('[device]\nfirmware = "model"\n[gains]\nilc_mo = 50\n', "[gains].ilc_mo"),
        ('[device]\nfirmware = "process"\nnode = "x:y"\n', "only for firmware = model or c"),
        ('[device]\nfirmware = "model"\nnode = "no_such_module:Node"\n', "cannot import"),
        (
            '[device]\nfirmware = "model"\nnode = "host.base.errors:Nothing"\n',
            "no callable 'Nothing'",
        ),
        ("not toml [", "not valid TOML"),
    ],
)
def test_a_bench_file_that_cannot_be_used_is_refused_in_one_line(text: str, message: str) -> None:
    with pytest.raises(BenchFileError) as err:
        _load(text)
    assert message in str(err.value)
    assert "\n" not in str(err.value)
    assert str(err.value).startswith("/nonexistent/bench.toml")


def test_an_external_device_with_no_interface_anywhere_is_refused(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG", "CAN_BITRATE"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(BenchFileError, match=r"\[bus\].interface: missing"):
        _load('[device]\nfirmware = "external"\n[clock]\nmode = "realtime"\n')


def test_an_external_device_takes_any_python_can_configuration() -> None:
    spec = _load(
        '[device]\nfirmware = "external"\n[clock]\nmode = "realtime"\n'
        '[bus]\ninterface = "slcan"\nchannel = "socket://127.0.0.1:5555"\nbitrate = 500000\n'
        "tty_baudrate = 115200\n"
    )
    assert spec.bus == {
        "interface": "slcan",
        "channel": "socket://127.0.0.1:5555",
        "bitrate": 500000,
        "tty_baudrate": 115200,
    }


def test_a_node_class_beside_the_bench_file_is_found(tmp_path: Path) -> None:
    (tmp_path / "mine.py").write_text(
        "from firmware_model.node import FirmwareNode\nclass Mine(FirmwareNode):\n    pass\n"
    )
    spec = _load('[device]\nfirmware = "model"\nnode = "mine.py:Mine"\n', tmp_path)
    factory = spec.node_factory()
    assert factory is not None and factory.__name__ == "Mine"


def test_a_missing_bench_file_is_said_with_the_shipped_names() -> None:
    with pytest.raises(BenchFileError, match="one of c, external, model, process"):
        load("no-such-bench")
    with pytest.raises(BenchFileError, match="bench file not found"):
        load("/nonexistent/bench.toml")


def test_the_starting_gains_are_raw_by_table_name() -> None:
    spec = _load('[device]\nfirmware = "model"\n[gains]\nilc_m0 = 50\npid_kp = 120.5\n')
    assert spec.gains == {"ilc_m0_q16": 50 << 16, "pid_kp_q16": round(120.5 * 65536)}
