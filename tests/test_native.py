"""The compiled build answers byte for byte as the source it was compiled from.

`CAN_GATEWAY_NATIVE=1 pip install .` compiles setup.py's NATIVE_MODULES (the
per-tick path) with mypyc. Compiled code enforces annotations at run time and
has its own dataclass and call machinery, so "same source" is not yet "same
answer": this test builds a compiled copy (tools/native_build.py, some 2.5 min,
kept by source hash in $CAN_GATEWAY_NATIVE_DIR or a temporary directory),
replays logs in a child process that imports that copy, and compares its
decisions JSONL and TX logs with this process's pure-Python replay. The logs: a
clean one and two damaged in every way tests/test_engines.py knows (gaps, CRC
errors, counter jumps, clocks stepping back, error frames, foreign frames) with
the shipped windowed model and crdnn_stream, both engines; the damaged one again
with the other regeneration scope and TSC1 off; and the integrator example (its
own DBC layout through a mapping). Every run is `can-gateway replay` as a user
types it.

Marked `native` (not in the default run: it needs mypy, gcc and the Python
headers); .ci/run runs it as its own stage.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from can_gateway.paths import default_model

ROOT = Path(__file__).resolve().parents[1]
STREAM_MODEL = ROOT / "models" / "crdnn_stream.onnx"

pytestmark = [
    pytest.mark.native,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler"),
    pytest.mark.skipif(not default_model().exists(), reason="no shipped model"),
]

# Runs in the child: the compiled copy first on sys.path, every native module compiled.
CHILD = """
import json, sys, importlib
from pathlib import Path
sys.path.insert(0, sys.argv[1])
jobs = json.loads(Path(sys.argv[2]).read_text())
modules = {name: importlib.import_module(name).__file__ for name in jobs["modules"]}
from can_gateway.cli import main
for args in jobs["runs"]:
    if main(args) != 0:
        raise SystemExit(f"replay failed: {args}")
print(json.dumps(modules))
"""


@pytest.fixture(scope="module")
def native_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("mypyc")
    target = os.environ.get("CAN_GATEWAY_NATIVE_DIR")
    directory = Path(target) if target else tmp_path_factory.mktemp("native") / "build"
    result = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "native_build.py"), str(directory)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return Path(result.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    from test_engines import damage

    from can_gateway.sim.buslog import write_bus_log
    from can_gateway.sim.simulate import simulate

    directory = tmp_path_factory.mktemp("native_logs")
    clean = directory / "clean.log"
    write_bus_log(simulate(3, 91), clean)
    return [
        clean,
        damage(clean, directory / "damaged1.log", 1),
        damage(clean, directory / "damaged2.log", 2),
    ]


def _modules() -> list[str]:
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        from native_build import native_modules
    finally:
        sys.path.remove(str(ROOT / "tools"))
    return [m.removesuffix(".py").replace("/", ".") for m in native_modules()]


def _replays(logs: list[Path], tmp_path: Path) -> list[tuple[str, list[str]]]:
    """(tag, `can-gateway replay` arguments without --out/--tx-log) of every run."""
    other = tmp_path / "other.toml"
    other.write_text('[strategy]\nscope = "loaded_forward"\n\n[engine]\ntsc1 = false\n')
    runs: list[tuple[str, list[str]]] = []
    models = [("windowed", [])]
    if STREAM_MODEL.exists():
        models.append(("stream", ["--model", str(STREAM_MODEL)]))
    for log in logs:
        for model, model_args in models:
            for engine in ("batch", "stream"):
                runs.append(
                    (
                        f"{log.stem}.{model}.{engine}",
                        ["replay", str(log), "--engine", engine, *model_args],
                    )
                )
    for engine in ("batch", "stream"):
        runs.append(
            (
                f"other_settings.{engine}",
                ["replay", str(logs[1]), "--engine", engine, "--config", str(other)],
            )
        )
    integrator = ROOT / "examples" / "integrator"
    runs.append(
        (
            "integrator",
            ["replay", str(integrator / "bus.log"), "--config", str(integrator / "gateway.toml")],
        )
    )
    return runs


def test_compiled_replay_is_byte_identical(
    native_dir: Path, logs: list[Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from can_gateway.cli import main

    runs = _replays(logs, tmp_path)

    def outputs(tag: str, kind: str) -> list[str]:
        return [
            "--out",
            str(tmp_path / f"{tag}.{kind}.jsonl"),
            "--tx-log",
            str(tmp_path / f"{tag}.{kind}.tx"),
            "--quiet",
        ]

    jobs = tmp_path / "jobs.json"
    jobs.write_text(
        json.dumps(
            {"modules": _modules(), "runs": [args + outputs(tag, "native") for tag, args in runs]}
        )
    )
    # The integrator's gateway.toml names its DBC relative to the example directory.
    child = subprocess.run(
        [sys.executable, "-c", CHILD, str(native_dir), str(jobs)],
        capture_output=True,
        text=True,
        cwd=ROOT / "examples" / "integrator",
    )
    assert child.returncode == 0, child.stderr[-3000:]
    loaded = json.loads(child.stdout.strip().splitlines()[-1])
    # The child ran the compiled modules, not the source beside them.
    assert loaded and all(path.endswith(".so") for path in loaded.values()), loaded

    monkeypatch.chdir(ROOT / "examples" / "integrator")
    for tag, args in runs:
        assert main(args + outputs(tag, "pure")) == 0, tag
        for suffix in ("jsonl", "tx"):
            pure = (tmp_path / f"{tag}.pure.{suffix}").read_bytes()
            native = (tmp_path / f"{tag}.native.{suffix}").read_bytes()
            assert pure, f"{tag}: empty {suffix}"
            assert native == pure, f"{tag}: the compiled build's {suffix} differs"
