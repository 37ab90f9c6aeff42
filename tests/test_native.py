"""The compiled build answers byte for byte as the source it was compiled from.

`CAN_GATEWAY_NATIVE=1 pip install .` compiles setup.py's NATIVE_MODULES (the
per-tick path) with mypyc. Compiled code enforces annotations at run time and
has its own dataclass and call machinery, so "same source" is not yet "same
answer": this test builds a compiled copy (tools/native_build.py, some 2.5 min,
kept by source hash in $CAN_GATEWAY_NATIVE_DIR or a temporary directory),
replays logs in a child process that imports that copy, and compares its
decisions JSONL and TX logs with this process's pure-Python replay. The logs: a
clean one and two damaged in every way tests/test_engines.py knows (gaps, CRC
errors, counter jumps, clocks stepping back, error frames, foreign frames); the
models: the shipped windowed one and crdnn_stream; both engines.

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
import json, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import importlib
from can_gateway.bench.replay import replay_once
jobs = json.loads(Path(sys.argv[2]).read_text())
modules = {}
for name in jobs["modules"]:
    module = importlib.import_module(name)
    modules[name] = module.__file__
for job in jobs["runs"]:
    replay_once(Path(job["log"]), job["model"], job["engine"], Path(job["out"]), Path(job["tx"]))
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


def test_compiled_replay_is_byte_identical(
    native_dir: Path, logs: list[Path], tmp_path: Path
) -> None:
    from can_gateway.bench.replay import replay_once

    models: list[str | None] = [None]
    if STREAM_MODEL.exists():
        models.append(str(STREAM_MODEL))
    runs = []
    for log in logs:
        for model in models:
            for engine in ("batch", "stream"):
                tag = f"{log.stem}.{'stream' if model else 'windowed'}.{engine}"
                runs.append(
                    {
                        "log": str(log),
                        "model": model,
                        "engine": engine,
                        "out": str(tmp_path / f"{tag}.native.jsonl"),
                        "tx": str(tmp_path / f"{tag}.native.tx"),
                        "tag": tag,
                    }
                )
    jobs = tmp_path / "jobs.json"
    jobs.write_text(json.dumps({"modules": _modules(), "runs": runs}))
    child = subprocess.run(
        [sys.executable, "-c", CHILD, str(native_dir), str(jobs)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert child.returncode == 0, child.stderr[-3000:]
    loaded = json.loads(child.stdout.strip().splitlines()[-1])
    # The child ran the compiled modules, not the source beside them.
    assert loaded and all(path.endswith(".so") for path in loaded.values()), loaded

    for run in runs:
        out, tx = tmp_path / f"{run['tag']}.jsonl", tmp_path / f"{run['tag']}.tx"
        replay_once(Path(run["log"]), run["model"], run["engine"], out, tx)
        native_out, native_tx = Path(run["out"]), Path(run["tx"])
        assert out.stat().st_size > 0 and tx.stat().st_size > 0
        assert native_out.read_bytes() == out.read_bytes(), f"{run['tag']}: decisions differ"
        assert native_tx.read_bytes() == tx.read_bytes(), f"{run['tag']}: tx logs differ"
