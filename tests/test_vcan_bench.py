"""The vcan bench's host-side parts: load arithmetic, capture analysis, report keys (no VM)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from can_gateway.bench import vcan

HYD, DRV, CMD = 0x18FF1021, 0x18FF1121, 0x0CFF2080  # PGNs 0xFF10, 0xFF11, 0xFF20


def test_load_is_a_frame_rate_from_the_frame_length():
    # 29-bit id, 8 bytes: 131 bits; 100 % of 1 Mbit/s is 7,634 frames/s
    assert vcan.frames_per_second(1.0) == pytest.approx(7633.6, abs=0.1)
    assert vcan.frames_per_second(0.5, bitrate=250_000) == pytest.approx(954.2, abs=0.1)


def _line(t: float, can_id: int) -> str:
    return f"({t:.6f}) vcan0 {can_id:08X}#0011223344556677"


def _capture(samples: int, answer_us: float, start: float = 100.0) -> list[str]:
    """Machine pairs every 20 ms (Drive 5 ms after Hydraulics), each answered after answer_us."""
    lines = []
    for k in range(samples):
        t = start + 0.02 * k
        lines += [_line(t, HYD), _line(t + 0.005, DRV), _line(t + 0.005 + answer_us * 1e-6, CMD)]
    return lines


def test_latency_is_from_the_completing_frame_to_the_command():
    lines = _capture(50, answer_us=700.0)
    lines.insert(4, "garbage line")
    found = vcan.analyse_capture(lines, [0xFF10, 0xFF11], 0xFF20, 100.0, 101.0)
    assert found["samples"] == 50 and found["commands"] == 50
    assert found["latencies_us"] == pytest.approx([700.0] * 50, abs=0.01)
    assert found["deadline_commands"] == 0


def test_a_command_with_no_new_machine_frame_is_counted_apart():
    lines = _capture(10, answer_us=300.0)
    lines.append(_line(100.0 + 0.02 * 9 + 0.015, CMD))  # a second command, nothing new before it
    found = vcan.analyse_capture(lines, [0xFF10, 0xFF11], 0xFF20, 100.0, 101.0)
    assert found["commands"] == 11 and len(found["latencies_us"]) == 10
    assert found["deadline_commands"] == 1


def test_only_the_measured_window_counts():
    found = vcan.analyse_capture(_capture(50, 500.0), [0xFF10, 0xFF11], 0xFF20, 100.5, 100.7)
    assert found["samples"] == 10 and found["commands"] == 10


def _bench_dir(
    tmp_path,
    gateway_us: float,
    naive_us: float,
    cpu: dict[str, float],
    native_us: float | None = None,
):
    directory = tmp_path / "bench"
    vcan.plan(
        directory,
        model=tmp_path / "m.onnx",
        settings=tmp_path / "s.toml",
        machine_log=tmp_path / "bus.log",
        native=tmp_path / "native" if native_us is not None else None,
    )
    runs = []
    kinds = [("gateway", gateway_us), ("naive", naive_us)]
    if native_us is not None:
        kinds.append(("gateway_native", native_us))
    for kind, answer in kinds:
        for load in (0.0, 0.5, 1.0):
            name = f"capture_{kind}_{round(100 * load)}.log"
            (directory / name).write_text("\n".join(_capture(50, answer * (1 + load))) + "\n")
            background = vcan.frames_per_second(load) * 0.98
            runs.append(
                {
                    "pipeline": kind,
                    "load": load,
                    "cangen": {},
                    "from": 100.0,
                    "to": 101.0,
                    "elapsed_s": 1.0,
                    "cpu_s": cpu[kind] * (1 + load),
                    "bus_frames": round(150 + background),
                    "capture": name,
                    "capture_lines": 150,
                }
            )
    (directory / "runs.json").write_text(json.dumps({"runs": runs, "pipelines": {}}))
    return directory


def test_report_has_the_acceptance_keys_and_judges_them(tmp_path):
    figures = vcan.report(_bench_dir(tmp_path, 400.0, 900.0, {"gateway": 0.1, "naive": 0.4}))
    assert figures["gateway_p99_us"] == pytest.approx(800.0, abs=0.5)
    assert figures["naive_p99_us"] == pytest.approx(1800.0, abs=0.5)
    assert figures["gateway_cpu_percent"] == pytest.approx(20.0)
    assert figures["naive_cpu_percent"] == pytest.approx(80.0)
    assert figures["gateway_commands_per_sample"] == 1.0
    assert figures["accepted"] is True
    full = [r for r in figures["runs"] if r["load_requested_percent"] == 100]
    assert len(full) == 2
    assert all(r["load_achieved_percent"] == pytest.approx(98.0, abs=0.1) for r in full)

    slower = vcan.report(_bench_dir(tmp_path, 900.0, 400.0, {"gateway": 0.1, "naive": 0.4}))
    assert slower["accepted"] is False and slower["p99_ratio_gateway_to_naive"] > 1


def test_the_native_gateway_runs_the_same_command_from_the_compiled_copy(tmp_path):
    directory = _bench_dir(
        tmp_path, 400.0, 900.0, {"gateway": 0.2, "naive": 0.4, "gateway_native": 0.1}, 300.0
    )
    pipelines = json.loads((directory / "plan.json").read_text())["pipelines"]
    assert pipelines["gateway_native"]["command"] == pipelines["gateway"]["command"]
    assert pipelines["gateway_native"]["env"] == {
        "PYTHONPATH": str((tmp_path / "native").resolve())
    }
    assert "env" not in pipelines["gateway"]  # the pure one runs as installed
    figures = vcan.report(directory)
    assert figures["gateway_native_p99_us"] == pytest.approx(600.0, abs=0.5)
    assert figures["gateway_native_cpu_percent"] == pytest.approx(20.0)
    assert figures["cpu_ratio_gateway_native_to_naive"] == pytest.approx(0.25)
    assert figures["p99_ratio_gateway_native_to_naive"] == pytest.approx(600 / 1800, abs=1e-3)
    assert figures["gateway_native_kept_up"] is True
    assert figures["gateway_cpu_percent"] == pytest.approx(40.0)  # the pure gateway's own
    assert len([r for r in figures["runs"] if r["load_requested_percent"] == 100]) == 3


def test_a_gateway_that_answered_few_samples_is_not_accepted(tmp_path):
    directory = _bench_dir(tmp_path, 400.0, 900.0, {"gateway": 0.1, "naive": 0.4})
    capture = directory / "capture_gateway_100.log"
    lines = capture.read_text().splitlines()
    # keep every machine frame but only one command in ten
    kept = [line for k, line in enumerate(lines) if "0CFF2080" not in line or k % 30 == 2]
    capture.write_text("\n".join(kept) + "\n")
    figures = vcan.report(directory)
    assert figures["gateway_p99_us"] < figures["naive_p99_us"]  # a p99 of a few answers...
    assert figures["gateway_kept_up"] is False and figures["accepted"] is False  # ...is no pass


def test_the_guest_side_imports_only_the_standard_library():
    # Under emulation importing numpy or cantools costs tens of seconds.
    code = (
        "import sys, can_gateway.bench.vcan as v; "
        "bad = [m for m in ('numpy', 'can', 'cantools', 'onnxruntime') if m in sys.modules]; "
        "sys.exit(str(bad) if bad else 0)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
