"""Settings: defaults < TOML < CAN_GATEWAY_* environment; a wrong setting is one line naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from can_gateway.cli import main
from can_gateway.config import ConfigError, Settings, load_settings

ROOT = Path(__file__).resolve().parents[1]


def test_defaults_without_file_or_environment():
    s = load_settings(environ={})
    assert s == Settings()
    assert s.bus.interface == "socketcan" and s.bus.channel == "can0"
    assert s.gateway.input_timeout_s == 0.06 and s.model.threads == 1


def test_the_build_and_tool_variables_are_no_settings():
    # CAN_GATEWAY_NATIVE=1 left exported after a native build must not stop the service
    tools = {
        "CAN_GATEWAY_NATIVE": "1",
        "CAN_GATEWAY_NATIVE_DIR": "/x",
        "CAN_GATEWAY_BENCH_DIR": "/y",
    }
    assert load_settings(environ=tools) == Settings()
    with pytest.raises(ConfigError, match="CAN_GATEWAY_NATIVES"):  # a typo is still one
        load_settings(environ={"CAN_GATEWAY_NATIVES": "1"})


def test_file_then_environment(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(
        '[bus]\ninterface = "virtual"\nchannel = "a"\nsource_addresses = [0x21, 3]\n[bus.options]\nreceive_own_messages = true\n[model]\nthreads = 2\n'
    )
    s = load_settings(
        path, environ={"CAN_GATEWAY_BUS__CHANNEL": "b", "CAN_GATEWAY_LOG__FORMAT": "json"}
    )
    assert (s.bus.interface, s.bus.channel, s.bus.source_addresses) == ("virtual", "b", (0x21, 3))
    assert s.bus.options == {"receive_own_messages": True}
    assert s.model.threads == 2 and s.log.format == "json"
    s2 = load_settings(
        environ={"CAN_GATEWAY_CONFIG": str(path), "CAN_GATEWAY_BUS__SOURCE_ADDRESSES": "0x10, 0x11"}
    )
    assert s2.bus.channel == "a" and s2.bus.source_addresses == (0x10, 0x11)


def test_the_shipped_deploy_config_is_valid():
    load_settings(ROOT / "deploy" / "config.toml", environ={})


@pytest.mark.parametrize(
    ("toml", "env", "needle"),
    [
        ("[bus]\nchanel = 'x'\n", {}, "bus.chanel: unknown setting"),
        ("[model]\nthreads = 0\n", {}, "model.threads"),
        ("[gateway]\ninput_timeout_s = 'soon'\n", {}, "gateway.input_timeout_s"),
        ("[bus]\nsource_addresses = [300]\n", {}, "bus.source_addresses"),
        ("[log]\nlevel = 'loud'\n", {}, "log.level"),
        ("[bus\n", {}, "not valid TOML"),
        ("", {"CAN_GATEWAY_MODEL__THREADS": "many"}, "model.threads"),
        ("", {"CAN_GATEWAY_THREADS": "2"}, "CAN_GATEWAY_THREADS"),
        ("", {"CAN_GATEWAY_BUS__SOURCE_ADDRESSES": "zz"}, "CAN_GATEWAY_BUS__SOURCE_ADDRESSES"),
    ],
)
def test_a_wrong_setting_is_one_line_naming_the_key(tmp_path, toml, env, needle):
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError) as info:
        load_settings(path, environ=env)
    message = str(info.value)
    assert needle in message and "\n" not in message


def test_run_with_a_wrong_setting_prints_one_line_and_exits_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[bus]\nbitrate = -5\n")
    assert main(["run", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bus.bitrate" in err[0]


def test_missing_config_file_is_one_line(tmp_path, capsys):
    assert main(["run", "--config", str(tmp_path / "nope.toml")]) == 2
    assert "config file not found" in capsys.readouterr().err


# --------------------------------------------------------------------------- calibration
@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("[calibration.BoomCylPressureDiff]\ngain = 20\n", "calibration.BoomCylPressureDiff.gain"),
        (
            "[calibration.BoomCylPressureDiff]\ngain = 0.05\n",
            "calibration.BoomCylPressureDiff.gain",
        ),
        (
            "[calibration.BoomCylPressureDiff]\noffset = 500\n",
            "calibration.BoomCylPressureDiff.offset",
        ),
        ("[calibration.BoomCylPressureDiff]\ngian = 2\n", "unknown setting"),
        ("[calibration.DirectionSelector]\ngain = 2\n", "DirectionSelector is an enum"),
        ("[calibration]\nBoomPressure = {gain = 2}\n", "unknown setting"),
    ],
)
def test_calibration_settings_are_checked_in_one_line(tmp_path, body, expected) -> None:
    from can_gateway.config import ConfigError, load_settings

    path = tmp_path / "machine.toml"
    path.write_text(body)
    with pytest.raises(ConfigError) as info:
        load_settings(path, environ={})
    assert expected in str(info.value) and "\n" not in str(info.value)


def test_calibration_settings_give_gain_and_offset_per_signal(tmp_path) -> None:
    from can_gateway.config import load_settings

    path = tmp_path / "machine.toml"
    path.write_text(
        '[calibration]\nmodel = "m"\n[calibration.BoomCylPressureDiff]\ngain = 0.5\noffset = -2\n'
    )
    calibration = load_settings(path, environ={}).calibration
    assert calibration is not None and calibration.model == "m"
    assert calibration.pairs() == {"BoomCylPressureDiff": (0.5, -2.0)}
