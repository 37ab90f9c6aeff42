"""Fuzz every parser that takes a user's file; only the parser's own error may come out.

    nice -n 10 .venv/bin/python tools/fuzz_parsers.py --inputs 1000000 [--target NAME] [--json OUT]

Targets (the parsers as they are imported today):

- `candump_lines`: adapters.logfile.parse_candump_lines (candump -L lines) -> LogFormatError
- `candump_arrays`: engine.candump.read_candump_arrays (the array reader, small odd
  chunks) -> LogFormatError; where it succeeds its frames must equal the line reader's
- `labels`: labels.read_labels (labels CSV, both forms) -> LabelsError
- `settings`: config.load_settings (the TOML) -> ConfigError
- `mapping`: load_settings on an integrator's TOML with a [mapping] section, then
  mapping.MappedCodec on its DBC -> ConfigError, MappingError
- `sidecar`: model.load_model_bundle (the model's .onnx.json) -> ModelError
- `sidecar_values`: the same, on the shipped sidecar with up to four of its JSON values
  replaced by values of other types (null, bools, numbers, NaN, text, lists, objects) or
  removed, as the input's bytes pick them (3 bytes an edit: which value, what instead):
  the checks after the JSON syntax, which byte edits mostly do not reach -> ModelError

Engine: atheris (libFuzzer, coverage-guided over the can_gateway modules it imports),
one child process per target, `-runs=N`, seeded with the committed files of that kind
(tests/golden/inputs, examples/integrator, deploy/config.toml, models/*.onnx.json)
and a dictionary of the format's tokens; its corpus lives under the tmp dir. Any
other exception stops the target with the input saved under the tmp dir and its
traceback printed (exit status 1). Without atheris (`--engine random`), the same
checks run on byte-level mutations of the seeds from Python's random.

`check(target, data)` is the one-input check; tests/test_fuzz_parsers.py drives it
with hypothesis (database under pytest's tmp dir) on a small count in the unit suite.
"""

from __future__ import annotations

import argparse
import copy
import io
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from json_report import finish_report  # tools/, first on the path of a script

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGETS = (
    "candump_lines",
    "candump_arrays",
    "labels",
    "settings",
    "mapping",
    "sidecar",
    "sidecar_values",
)
SIDECAR_MODEL = "dnn_w25"

DICTIONARIES: dict[str, list[bytes]] = {
    "candump": [b"(", b")", b" ", b"#", b"##", b"R", b"r", b"\n", b"can0", b"vcan0", b"0CFF1021"]
    + [b"1700000000.000000", b"-1.5", b"nan", b"inf", b"1e309", b"20000000", b"FFFFFFFF"],
    "labels": [b",", b"\n", b"t", b"phase", b"start", b"end", b"travel", b"loading"]
    + [b"unloading", b"unknown", b"nan", b"inf", b"-1", b"1e309", b"\xef\xbb\xbf", b'"'],
    "toml": [b"=", b"[", b"]", b"[[", b'"', b"'", b"{", b"}", b",", b"\n", b"true", b"false"]
    + [b"nan", b"inf", b"-inf", b"-1", b"0", b"1e309", b"0x", b"1979-05-27", b"[mapping]"]
    + [b"[bus]", b"[gateway]", b"[strategy]", b"[ood]", b"[mapping.inputs.VehicleSpeed]"]
    + [b"cycle_ms", b"timeout_ms", b"unit", b"invert", b"enum", b"sign_from", b"message"]
    + [b"signal", b"negative", b"counter", b"crc", b"dbc", b"source_addresses"],
    "json": [b"{", b"}", b"[", b"]", b":", b",", b'"', b"null", b"true", b"false", b"NaN"]
    + [b"Infinity", b"-Infinity", b"1e999", b"-1", b"0", b"[]", b"{}", b'""', b'"window"']
    + [b'"inputs"', b'"input_envelope"', b'"format"', b'"normalisation"', b'"classes"'],
}
DICT_OF = {
    "candump_lines": "candump",
    "candump_arrays": "candump",
    "labels": "labels",
    "settings": "toml",
    "mapping": "toml",
    "sidecar": "json",
    "sidecar_values": "json",
}
# What sidecar_values puts in place of a value (one more choice: remove the key or item).
SIDECAR_VALUES: list[Any] = [None, True, False, 0, 1, -1, 0.02, 0.5, 1e308, math.nan]
SIDECAR_VALUES += [math.inf, -math.inf, "", "x", "0.02", "NaN", [], [0], [1.0] * 5, ["a"]]
SIDECAR_VALUES += [{}, {"a": 1}, {"signals": []}, 25, 2**63]


def seeds(target: str) -> list[bytes]:
    g = ROOT / "tests" / "golden" / "inputs"
    ex = ROOT / "examples" / "integrator"
    if target in ("candump_lines", "candump_arrays"):
        out = []
        for p in (g / "damaged.log", g / "clean.log", ex / "bus.log"):
            lines = p.read_bytes().splitlines(True)
            out += [b"".join(lines[i : i + 40]) for i in (0, 1000, 5000) if i < len(lines)]
        return out
    if target == "labels":
        lines = (g / "truth.csv").read_bytes().splitlines(True)
        segments = (
            b"start,end,phase\n1700000000.0,1700000004.5,travel\n1700000004.5,1700000009,loading\n"
        )
        return [b"".join(lines[:30]), segments, (ex / "truth.csv").read_bytes()[:2000]]
    if target == "settings":
        return [(ROOT / "deploy" / "config.toml").read_bytes()] + [
            p.read_bytes() for p in (g / "loaded_forward.toml", g / "sources.toml")
        ]
    if target == "mapping":
        return [(ex / "gateway.toml").read_bytes()]
    if target == "sidecar":
        return [(ROOT / "models" / f"{SIDECAR_MODEL}.onnx.json").read_bytes()]
    if target == "sidecar_values":
        return [b""]  # no edit: the shipped sidecar
    raise KeyError(target)


def _json_paths(value: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path into a JSON document (lists: their first 6 items)."""
    out = [path] if path else []
    if isinstance(value, dict):
        for k, v in value.items():
            out += _json_paths(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value[:6]):
            out += _json_paths(v, (*path, i))
    return out


class Checker:
    """The one-input check of each target; files go to a scratch dir of its own."""

    def __init__(self, scratch: Path) -> None:
        from can_gateway.adapters.logfile import LogFormatError, parse_candump_lines, read_frames
        from can_gateway.analysis.labels import LabelsError, read_labels
        from can_gateway.codec.mapped import MappedCodec, MappingError
        from can_gateway.config import ConfigError, load_settings
        from can_gateway.model import ModelError, load_model_bundle
        from can_gateway.replay.candump_arrays import read_candump_arrays

        self.scratch = scratch
        scratch.mkdir(parents=True, exist_ok=True)
        self.log = scratch / "fuzz.log"
        self.csv = scratch / "labels.csv"
        self.toml = scratch / "settings.toml"
        (scratch / "integrator.dbc").write_bytes(
            (ROOT / "examples" / "integrator" / "integrator.dbc").read_bytes()
        )
        onnx = scratch / f"{SIDECAR_MODEL}.onnx"
        onnx.write_bytes((ROOT / "models" / f"{SIDECAR_MODEL}.onnx").read_bytes())
        self.onnx = onnx
        self.sidecar = scratch / f"{SIDECAR_MODEL}.onnx.json"
        self.sidecar_doc = json.loads((ROOT / "models" / f"{SIDECAR_MODEL}.onnx.json").read_text())
        self.sidecar_paths = _json_paths(self.sidecar_doc)
        self.parse_lines = parse_candump_lines
        self.read_arrays = read_candump_arrays
        self.read_frames = read_frames
        self.read_labels = read_labels
        self.load_settings = load_settings
        self.mapped_codec = MappedCodec
        self.load_model = load_model_bundle
        self.allowed: dict[str, tuple[type[BaseException], ...]] = {
            "candump_lines": (LogFormatError,),
            "candump_arrays": (LogFormatError,),
            "labels": (LabelsError,),
            "settings": (ConfigError,),
            "mapping": (ConfigError, MappingError),
            "sidecar": (ModelError,),
            "sidecar_values": (ModelError,),
        }
        self.counts: dict[str, int] = {}

    def check(self, target: str, data: bytes) -> str:
        """Run one input; 'ok' or the allowed error's name. Anything else raises."""
        try:
            getattr(self, "_" + target)(data)
        except self.allowed[target] as exc:
            return type(exc).__name__
        return "ok"

    def _candump_lines(self, data: bytes) -> None:
        notes: list[str] | None = [] if len(data) % 2 else None
        lines = io.BytesIO(data)  # lines as a file gives them
        for f in self.parse_lines(self.log, lines, 1, notes):
            assert isinstance(f.t, float) and 0 <= f.can_id < 1 << 29, f

    def _candump_arrays(self, data: bytes) -> None:
        """The batch engine's reader against the stream engine's on the same file."""
        self.log.write_bytes(data)
        # mostly whole-file chunks (the array parser's case), now and then small odd ones
        chunk = 16 + data[0] if data and data[0] < 32 else 1 << 20
        outcome = []
        for read in (
            lambda: [
                a.frame(i)
                for a in self.read_arrays(self.log, chunk, None, [])
                for i in range(len(a))
            ],
            lambda: list(self.read_frames(self.log, None, [])),
        ):
            try:
                outcome.append(read())
            except self.allowed["candump_arrays"] as exc:
                outcome.append(type(exc))
        arrays, lines = outcome
        if isinstance(arrays, list) and isinstance(lines, list):
            same = len(arrays) == len(lines) and all(
                (a.t == b.t or (a.t != a.t and b.t != b.t)) and a[1:] == b[1:]
                for a, b in zip(arrays, lines, strict=True)
            )
        else:
            same = arrays == lines
        assert same, (
            f"array reader and line reader differ: {str(arrays)[:300]} / {str(lines)[:300]}"
        )
        if not isinstance(arrays, list):
            raise arrays("both readers refused the log")

    def _labels(self, data: bytes) -> None:
        self.csv.write_bytes(data)
        self.read_labels(self.csv)

    def _settings(self, data: bytes) -> None:
        self.toml.write_bytes(data)
        self.load_settings(self.toml, environ={})

    def _mapping(self, data: bytes) -> None:
        self.toml.write_bytes(data)
        settings = self.load_settings(self.toml, environ={})
        if settings.mapping is not None:
            self.mapped_codec(settings.mapping, settings.gateway.dbc)

    def _sidecar(self, data: bytes) -> None:
        self.sidecar.write_bytes(data)
        self.load_model(self.onnx)

    def _sidecar_values(self, data: bytes) -> None:
        self.sidecar.write_text(json.dumps(self.edited_sidecar(data)))
        self.load_model(self.onnx)

    def edited_sidecar(self, data: bytes) -> Any:
        """The shipped sidecar with the edits `data` picks (3 bytes each, at most 4)."""
        doc = copy.deepcopy(self.sidecar_doc)
        for i in range(0, min(len(data), 12) - 2, 3):
            path = self.sidecar_paths[
                int.from_bytes(data[i : i + 2], "little") % len(self.sidecar_paths)
            ]
            choice = data[i + 2] % (len(SIDECAR_VALUES) + 1)
            parent = doc
            try:
                for key in path[:-1]:
                    parent = parent[key]
                if choice == len(SIDECAR_VALUES):
                    del parent[path[-1]]
                else:
                    parent[path[-1]] = copy.deepcopy(SIDECAR_VALUES[choice])
            except (KeyError, IndexError, TypeError):
                continue  # an earlier edit took that path away
        return doc


def mutate(rng: random.Random, data: bytes, pool: list[bytes], tokens: list[bytes]) -> bytes:
    """A few byte-level edits: flips, random bytes, tokens, deletions, splices."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, 6)):
        op = rng.randrange(6)
        pos = rng.randint(0, len(buf))
        if op == 0 and buf:
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            buf[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
        elif op == 2:
            buf[pos:pos] = rng.choice(tokens)
        elif op == 3 and buf:
            del buf[pos : pos + rng.randint(1, 16)]
        elif op == 4:
            other = rng.choice(pool)
            a = rng.randint(0, len(other))
            buf[pos:pos] = other[a : a + rng.randint(1, 64)]
        elif op == 5 and buf:
            i = rng.randrange(len(buf))
            buf[i : i + 1] = rng.choice(tokens)
    return bytes(buf)


def _run_random(target: str, n: int, seed: int, scratch: Path) -> dict[str, Any]:
    checker = Checker(scratch)
    rng = random.Random(seed)
    pool = seeds(target)
    tokens = DICTIONARIES[DICT_OF[target]]
    verdicts: dict[str, int] = {}
    for _ in range(n):
        data = mutate(rng, rng.choice(pool), pool, tokens)
        try:
            v = checker.check(target, data)
        except Exception:
            (scratch / "crash").write_bytes(data)
            raise
        verdicts[v] = verdicts.get(v, 0) + 1
    return verdicts


def _worker(target: str, n: int, scratch: Path, engine: str, seed: int) -> int:
    """One target in this process; prints one JSON line with the verdicts at the end."""
    started = time.monotonic()
    if engine == "random":
        verdicts = _run_random(target, n, seed, scratch)
        print(
            json.dumps({"inputs": n, "verdicts": verdicts, "seconds": time.monotonic() - started})
        )
        return 0
    import atheris

    with atheris.instrument_imports(include=["can_gateway"]):
        checker = Checker(scratch / "files")
    verdicts: dict[str, int] = {}
    runs = [0]

    def one_input(data: bytes) -> None:
        v = checker.check(target, data)
        verdicts[v] = verdicts.get(v, 0) + 1
        runs[0] += 1
        if runs[0] == n:
            print(
                json.dumps(
                    {"inputs": n, "verdicts": verdicts, "seconds": time.monotonic() - started}
                ),
                flush=True,
            )

    corpus = scratch / "corpus"
    corpus.mkdir(parents=True, exist_ok=True)
    for i, s in enumerate(seeds(target)):
        (corpus / f"seed{i}").write_bytes(s)
    dict_file = scratch / "tokens.dict"
    dict_file.write_text(
        "".join(
            '"' + "".join(f"\\x{b:02x}" for b in tok) + '"\n'
            for tok in DICTIONARIES[DICT_OF[target]]
        )
    )
    atheris.Setup(
        [
            sys.argv[0],
            f"-runs={n}",
            f"-seed={seed}",
            f"-dict={dict_file}",
            f"-artifact_prefix={scratch}/",
            "-print_final_stats=1",
            str(corpus),
        ],
        one_input,
    )
    atheris.Fuzz()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--inputs", type=int, default=10_000, help="inputs per target")
    ap.add_argument("--target", action="append", choices=TARGETS)
    ap.add_argument("--engine", choices=("atheris", "random"), default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--worker", choices=TARGETS, help=argparse.SUPPRESS)
    ap.add_argument("--scratch", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    engine = args.engine
    if engine is None:
        try:
            import atheris  # noqa: F401

            engine = "atheris"
        except ImportError:
            engine = "random"
    if args.worker:
        return _worker(args.worker, args.inputs, args.scratch, engine, args.seed)

    results: dict[str, Any] = {}
    failed = False
    for target in args.target or TARGETS:
        scratch = Path(tempfile.mkdtemp(prefix=f"fuzz-{target}-"))
        started = time.monotonic()
        cpu0 = os.times()
        proc = subprocess.run(
            [sys.executable, __file__, "--worker", target, "--inputs", str(args.inputs)]
            + ["--scratch", str(scratch), "--engine", engine, "--seed", str(args.seed)],
            capture_output=True,
            text=True,
        )
        cpu1 = os.times()
        wall = time.monotonic() - started
        cpu = (cpu1.children_user - cpu0.children_user) + (
            cpu1.children_system - cpu0.children_system
        )
        summary = next(
            (json.loads(line) for line in proc.stdout.splitlines() if line.startswith('{"inputs"')),
            None,
        )
        ok = proc.returncode == 0 and summary is not None
        res: dict[str, Any] = {
            "engine": engine,
            "inputs": summary["inputs"] if summary else None,
            "verdicts": summary["verdicts"] if summary else None,
            "seconds_wall": round(wall, 1),
            "seconds_cpu": round(cpu, 1),
            "uncaught": 0 if ok else 1,
        }
        if engine == "atheris":
            cov = [ln for ln in proc.stderr.splitlines() if ln.startswith("#") and "cov:" in ln]
            res["libfuzzer_last"] = cov[-1] if cov else None
        if not ok:
            failed = True
            res["error"] = (proc.stderr or proc.stdout)[-4000:]
            res["scratch"] = str(scratch)
        results[target] = res
        print(
            f"{target}: {res['inputs']} inputs, {res['seconds_wall']} s wall, "
            f"{res['seconds_cpu']} s CPU, verdicts {res['verdicts']}"
            + ("" if ok else f"\n  UNCAUGHT (input kept in {scratch}):\n{res['error']}")
        )
    return finish_report(args.json, "targets", results, failed)


if __name__ == "__main__":
    raise SystemExit(main())
