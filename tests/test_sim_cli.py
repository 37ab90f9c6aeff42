"""`can-gateway simulate` end to end, as a user runs it."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from can_gateway.paths import default_dbc
from can_gateway.sim import read_truth_csv


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "can_gateway", "simulate", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_simulate_writes_log_and_truth(tmp_path: Path) -> None:
    out = tmp_path / "x"
    proc = run("--out", str(out), "--cycles", "3", "--seed", "1")
    assert proc.returncode == 0, proc.stderr
    assert "samples" in proc.stdout and "loading" in proc.stdout and "frames" in proc.stdout
    t, phase, signals = read_truth_csv(out / "truth.csv")
    with can.CanutilsLogReader(str(out / "bus.log")) as reader:
        frames = sum(1 for _ in reader)
    assert frames == 2 * len(t) and len(t) > 3 * 20 * 50
    assert f"{frames} frames" in proc.stdout
    assert not (out / "signals.png").exists()


def test_simulate_options_and_plot(tmp_path: Path) -> None:
    out = tmp_path / "y"
    proc = run(
        "--out",
        str(out),
        "--cycles",
        "1",
        "--seed",
        "2",
        "--driver",
        "novice",
        "--material",
        "wet",
        "--distance",
        "12",
        "--label-noise",
        "0.05",
        "--plot",
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "signals.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "label noise 5.0 %" in proc.stdout


def test_bad_options_give_one_line_errors(tmp_path: Path) -> None:
    for args in (["--cycles", "0"], ["--label-noise", "1.5"], ["--distance", "1"]):
        proc = run("--out", str(tmp_path / "z"), *args)
        assert proc.returncode == 2, args
        assert (
            proc.stderr.strip().count("\n") == 0
            and "error" in proc.stderr
            and "Traceback" not in proc.stderr
        )
    proc = run("--out", str(tmp_path / "z"), "--driver", "nobody")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_acceptance_30_cycles_under_a_minute_and_cantools_decodes_every_frame(
    tmp_path: Path,
) -> None:
    out = tmp_path / "s"
    started = time.monotonic()
    proc = run("--out", str(out), "--cycles", "30", "--seed", "7")
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - started < 60
    log = (out / "bus.log").read_bytes()
    cantools = Path(sys.executable).with_name("cantools")
    decoded = subprocess.run(
        [str(cantools), "decode", str(default_dbc())], input=log, capture_output=True, timeout=600
    )
    assert decoded.returncode == 0
    text = decoded.stdout.decode()
    frames = log.count(b"\n")
    assert text.count("WL_Hydraulics(") + text.count("WL_Drive(") == frames
    assert "Unknown" not in text and "rror" not in text


def test_several_drivers_after_one_option(tmp_path: Path) -> None:
    proc = run(
        "--out", str(tmp_path / "d"), "--cycles", "8", "--seed", "3", "--driver", "senior", "novice"
    )
    assert proc.returncode == 0, proc.stderr
    assert "drivers: novice, senior" in proc.stdout


def test_plot_without_matplotlib_is_one_clear_line(tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "from can_gateway.cli import main\n"
        f"sys.exit(main(['simulate', '--out', {str(tmp_path / 'p')!r}, '--cycles', '1', '--plot']))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "matplotlib" in proc.stderr and "pip install" in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr
    assert not (tmp_path / "p" / "bus.log").exists()  # failed before the work
