"""The lazy command line: help, unknown commands, and optional dependencies that fail alone."""

from __future__ import annotations

import os
import subprocess
import sys
import types

import pytest

from can_gateway import cli


def test_help_lists_available_commands(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([]) == 2
    out = capsys.readouterr().out
    assert "can-gateway" in out


def test_unknown_command_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["no-such-command"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown command" in err[0]


def _fake_command(
    monkeypatch: pytest.MonkeyPatch, name: str, run: object, extra: str | None = None
) -> None:
    module = types.ModuleType(f"can_gateway_test_cmd_{name}")
    module.HELP = "test command"  # type: ignore[attr-defined]
    module.add_arguments = lambda parser: parser.add_argument("--x", type=int, default=1)  # type: ignore[attr-defined]
    module.run = run  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(cli.COMMANDS, name, (module.__name__, "test", extra))
    monkeypatch.setattr(cli, "_available", lambda m: True)


def test_missing_optional_dependency_fails_alone_with_a_hint(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def run(args: object) -> int:
        raise ModuleNotFoundError("No module named 'torch'", name="torch")

    _fake_command(monkeypatch, "needs-torch", run, extra="train")
    assert cli.main(["needs-torch"]) == 3
    err = capsys.readouterr().err
    assert "'torch'" in err and "can-gateway[train]" in err and "Traceback" not in err


def test_cli_error_is_one_line_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def run(args: object) -> int:
        raise cli.CliError("the log file /nope does not exist")

    _fake_command(monkeypatch, "fails", run)
    assert cli.main(["fails"]) == 2
    assert (
        capsys.readouterr().err.strip()
        == "can-gateway fails: error: the log file /nope does not exist"
    )


def test_command_receives_its_own_arguments(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[int] = []
    _fake_command(monkeypatch, "echo", lambda args: seen.append(args.x) or 0)
    assert cli.main(["echo", "--x", "7"]) == 0
    assert seen == [7]


def test_python_dash_m_entry_point_runs() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "can_gateway", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0
    assert proc.stdout.startswith("can-gateway ")
    # the checkout is never compiled; its replay kernels are when numba is installed
    build = proc.stdout.rstrip().partition("(")[2]
    assert build.startswith("pure Python; replay kernels "), proc.stdout
    interpreted = subprocess.run(
        [sys.executable, "-m", "can_gateway", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "CAN_GATEWAY_KERNELS": "python"},
    )
    assert interpreted.stdout.rstrip().endswith("(pure Python; replay kernels interpreted)")
