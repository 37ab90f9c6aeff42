"""`can-gateway check`: the example passes; a broken mapping gets one line per problem."""

from __future__ import annotations

from pathlib import Path

import pytest

from can_gateway.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "integrator"


def _example_copy(tmp_path: Path, *replacements: tuple[str, str]) -> Path:
    text = (EXAMPLE / "gateway.toml").read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new, 1)
    (tmp_path / "integrator.dbc").write_text((EXAMPLE / "integrator.dbc").read_text())
    path = tmp_path / "gateway.toml"
    path.write_text(text)
    return path


def _problems(out: str) -> list[str]:
    return [line.strip() for line in out.splitlines() if line.strip().startswith("PROBLEM")]


def test_example_and_default_layout_pass(capsys):
    assert main(["check", "--config", str(EXAMPLE / "gateway.toml")]) == 0
    out = capsys.readouterr().out
    assert _problems(out) == [] and out.rstrip().endswith("0 problems")
    assert "VehicleSpeed <- CCVS1.WheelBasedVehicleSpeed" in out
    assert "E2E: none (timeout always)" in out  # CCVS1
    assert main(["check"]) == 0
    assert "WL_Drive: 0x0cff1103, every 20 ms" in capsys.readouterr().out


def test_broken_mapping_one_line_per_problem(tmp_path, capsys):
    config = _example_copy(
        tmp_path,
        ('signal = "LiftCylDeltaP"', 'signal = "LiftPressure"'),  # missing signal
        ('signal = "TiltCylDeltaP"          # kPa', 'unit = "km/h"\nsignal = "TiltCylDeltaP"  #'),
        ("[mapping.messages.CCVS1]\ncycle_ms = 20", "[mapping.messages.CCVS1]\ncycle_ms = 100"),
    )
    assert main(["check", "--config", str(config), "--quiet"]) == 1
    out = capsys.readouterr().out
    problems = _problems(out)
    assert len(problems) == 3, out
    unit, missing, cycle = problems
    assert missing == (
        "PROBLEM inputs.BoomCylPressureDiff: message HYD_Pressures has no signal LiftPressure"
    )
    assert unit.startswith("PROBLEM inputs.BucketCylPressureDiff: HYD_Pressures.TiltCylDeltaP:")
    assert "cannot convert km/h (speed) to bar (pressure)" in unit
    assert cycle.startswith("PROBLEM messages.CCVS1: cycle 100 ms is slower than the 50 Hz")
    assert out.rstrip().endswith("3 problems")


@pytest.mark.parametrize(
    ("replacement", "expected"),
    [
        (
            ('"2" = "forward", ', ""),
            "inputs.DirectionSelector: enum maps no raw value to forward",
        ),
        (
            (
                '[mapping.inputs.VehicleSpeed]\nmessage = "CCVS1"',
                '[mapping.inputs.VehicleSpeed]\nmessage = "CCVS2"',
            ),
            "inputs.VehicleSpeed: integrator.dbc has no message CCVS2",  # + CCVS1 now unused
        ),
        (
            ("timeout_ms = 60\ncounter = false", "timeout_ms = 10\ncounter = false"),
            "timeout 10 ms is shorter",
        ),
        (
            ('regen = "RegenRequest"', 'regen = "Regen"'),
            "command.regen: message GW_CycleState has no signal Regen",
        ),
        (("unloading = 3 }", "unloading = 9 }"), "command.phase_values: {'unloading': 9} outside"),
        (
            ('counter = "RollingCounter"', 'counter = "AliveCounter"'),
            "no counter signal AliveCounter",
        ),
    ],
)
def test_each_kind_of_problem_is_named(tmp_path, capsys, replacement, expected):
    config = _example_copy(tmp_path, replacement)
    assert main(["check", "--config", str(config), "--quiet"]) == 1
    problems = _problems(capsys.readouterr().out)
    assert expected in problems[0], problems
    extra = ["PROBLEM messages.CCVS1: carries no mapped input"] if "CCVS2" in expected else []
    assert problems[1:] == extra


def test_coarse_or_narrow_signals_are_problems(tmp_path, capsys):
    dbc = (EXAMPLE / "integrator.dbc").read_text()
    dbc = dbc.replace(
        "TiltCylDeltaP : 0|16@1- (2,0) [-40000|40000]",
        "TiltCylDeltaP : 0|16@1- (500,0) [-40000|40000]",
    )
    dbc = dbc.replace(
        "LiftCylDeltaP : 16|16@1- (2,0) [-40000|40000]", "LiftCylDeltaP : 16|16@1- (2,0) [0|20000]"
    )
    config = _example_copy(tmp_path)
    (tmp_path / "integrator.dbc").write_text(dbc)
    assert main(["check", "--config", str(config), "--quiet"]) == 1
    problems = _problems(capsys.readouterr().out)
    assert len(problems) == 2, problems
    assert "inputs.BucketCylPressureDiff: resolution 5 bar is coarser" in problems[0]
    assert "inputs.BoomCylPressureDiff: range 0..200 bar does not cover the model's" in problems[1]


def test_unreadable_config_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[mapping]\ninputs = 3\n")
    assert main(["check", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "mapping.inputs" in err


def test_own_j1939_address_colliding_with_a_machine_message_is_refused(tmp_path, capsys):
    # WL_Hydraulics comes from 0x21 in the shipped layout: a gateway claiming 0x21 would
    # send from a machine controller's address
    config = tmp_path / "collide.toml"
    config.write_text("[j1939]\npreferred_address = 0x21\n")
    assert main(["check", "--config", str(config)]) == 1
    problems = _problems(capsys.readouterr().out)
    assert problems == [
        "PROBLEM j1939: the gateway's own address 0x21 is the source address of machine "
        "message WL_Hydraulics (0x0cff1021): set j1939.preferred_address to an address no "
        "other node uses"
    ]
    # the integrator's controllers, by bus.source_addresses, and the mapping's own address
    example = _example_copy(tmp_path, ("source_address = 0x4A", "source_address = 0x2A"))
    assert main(["check", "--config", str(example)]) == 1
    problems = _problems(capsys.readouterr().out)
    assert any("own address 0x2a is in bus.source_addresses" in p for p in problems), problems
    assert main(["check"]) == 0
    assert "j1939: own address 0x80 is no machine message's source address" in (
        capsys.readouterr().out
    )
