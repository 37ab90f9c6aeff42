"""Mutation testing of the safety modules (core/ and the command encoding), one at a time.

    nice -n 10 .venv/bin/python tools/mutation.py --json reports/mutation.json
    .venv/bin/python tools/mutation.py --module monitor --json /tmp/m.json
    .venv/bin/python tools/mutation.py --changed-since origin/main --max-seconds 540 --json OUT

Each safety module is mutated by mutmut (PyPI, `dev` extra) in a copy of the checkout
under the temporary directory, and every mutant is run against the tests that cover that
module only (`MODULES` below; mutmut narrows further to the tests that call the mutated
function), single process, with mutmut's per-mutant time limit (15 x the tests' own
time + 1 s, CPU time). Hypothesis runs with a fixed seed so a verdict does not depend on
the draw.

A mutant is killed when a test fails (or it times out); it survived when every test
passed, or when no test reached the mutated function at all ("no tests": counted as
survived, that is a test gap too). Mutants that change nothing observable are listed
in tests/mutation_equivalent.toml (module, the mutant's stable id, a one-line reason)
and counted apart. The stable id is `function: old line -> new line` (the lines that
the mutant changes, stripped), so it survives edits elsewhere in the file.

Output (`--json OUT`): {"modules": {NAME: {"killed", "survived", "equivalent", "score",
"timeout", "no_tests", "not_checked", "seconds", "complete", "survivors": [ids]}}} with
score = killed / (killed + survived) (timeouts count as killed). Exit status 1 when a
checked mutant survived that is not listed as equivalent, or a score is under
`--fail-under` (0.95); with `--baseline FILE` (tests/mutation_baseline.json, what CI
uses while survivors remain) only when a module scores under its recorded score.
A module cut short by `--max-seconds` is judged on the mutants it checked and marked
"complete": false.

`--changed-since REV` runs only the modules whose source or test files differ between
REV and the working tree (git diff), so CI pays for what the change touched.
"""

from __future__ import annotations

import argparse
import ast
import difflib
import fnmatch
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from json_report import finish_report  # tools/, first on the path of a script

ROOT = Path(__file__).resolve().parents[1]
EQUIVALENT_FILE = ROOT / "tests" / "mutation_equivalent.toml"
COPY = ("can_gateway", "tests", "dbc", "models", "examples", "pyproject.toml", "setup.py")


@dataclass(frozen=True)
class SafetyModule:
    path: str
    tests: tuple[str, ...]


# The safety modules and the tests that cover each (pytest node paths from the root).
MODULES: dict[str, SafetyModule] = {
    "e2e": SafetyModule("can_gateway/core/e2e.py", ("tests/test_e2e.py", "tests/test_tsc1.py")),
    "monitor": SafetyModule(
        "can_gateway/core/monitor.py",
        ("tests/test_monitor.py", "tests/test_monitor_properties.py"),
    ),
    "plausibility": SafetyModule(
        "can_gateway/core/plausibility.py",
        ("tests/test_plausibility.py", "tests/test_monitor.py"),
    ),
    "ood": SafetyModule("can_gateway/core/ood.py", ("tests/test_ood.py",)),
    "supervisor": SafetyModule(
        "can_gateway/core/supervisor.py",
        (
            "tests/test_supervisor.py",
            "tests/test_supervisor_lag.py",
            "tests/test_supervisor_properties.py",
            "tests/test_supervisor_reference.py",
            "tests/test_supervisor_durations.py",
        ),
    ),
    "strategy": SafetyModule(
        "can_gateway/core/strategy.py",
        (
            "tests/test_strategy.py",
            "tests/test_strategy_properties.py",
            "tests/test_strategy_scope.py",
            "tests/test_tsc1.py",
            "tests/test_energy_shaft.py",
        ),
    ),
    "j1939": SafetyModule(
        "can_gateway/core/j1939.py", ("tests/test_j1939.py", "tests/test_j1939_properties.py")
    ),
    # Not the pure core, but the last step of every command: ids, value sets, counters.
    "commands": SafetyModule("can_gateway/gateway/commands.py", ("tests/test_commands.py",)),
}

KILLED_CODES = {1, 3}
TIMEOUT_CODES = {36, -24, 24, 152, 255}
SURVIVED_CODES = {0}
NO_TESTS_CODES = {5, 33}


def load_equivalents(path: Path = EQUIVALENT_FILE) -> dict[str, dict[str, str]]:
    """{module: {mutant id: reason}} from the committed list."""
    if not path.exists():
        return {}
    data = tomllib.loads(path.read_text("utf-8"))
    out: dict[str, dict[str, str]] = {}
    for entry in data.get("equivalent", []):
        module, mutant, reason = entry["module"], entry["mutant"], entry["reason"].strip()
        if module not in MODULES:
            raise SystemExit(f"{path}: unknown module {module!r}")
        if not reason:
            raise SystemExit(f"{path}: {module} {mutant!r} has no reason")
        out.setdefault(module, {})[mutant] = reason
    return out


def changed_modules(rev: str) -> list[str]:
    """Modules whose source or tests differ between `rev` and the working tree."""
    out = subprocess.run(
        ["git", "diff", "--name-only", rev, "--"],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    changed = set(out)
    picked = []
    for name, mod in MODULES.items():
        if mod.path in changed or any(t in changed for t in mod.tests):
            picked.append(name)
    if "tests/mutation_equivalent.toml" in changed or "tools/mutation.py" in changed:
        picked = list(MODULES)
    return picked


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout


def changed_functions(rev: str, name: str) -> list[str] | None:
    """mutmut name patterns of the module's functions changed since `rev`, or None for
    the whole module (a change outside any function, or to one of its test files)."""
    mod = MODULES[name]
    if any(_git("diff", "--name-only", rev, "--", t).strip() for t in mod.tests):
        return None
    lines: set[int] = set()
    for hunk in _git("diff", "-U0", rev, "--", mod.path).splitlines():
        if hunk.startswith("@@"):
            new = hunk.split("+", 1)[1].split(" ", 1)[0]
            start, _, count = new.partition(",")
            n = int(count) if count else 1
            lines.update(range(int(start), int(start) + max(n, 1)))
    if not lines:
        return []
    tree = ast.parse((ROOT / mod.path).read_text("utf-8"))
    dotted = mod.path.removesuffix(".py").replace("/", ".")
    patterns: set[str] = set()
    for line in lines:
        owner = None
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                for item in node.body:
                    if isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef) and (
                        item.lineno <= line <= (item.end_lineno or item.lineno)
                    ):
                        owner = f"{dotted}.xǁ{node.name}ǁ{item.name}__mutmut_*"
            elif (
                isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
                and node in tree.body
                and node.lineno <= line <= (node.end_lineno or node.lineno)
            ):
                owner = f"{dotted}.x_{node.name}__mutmut_*"
        if owner is None:
            return None  # module-level code (tables, constants): everything may depend on it
        patterns.add(owner)
    return sorted(patterns)


def _function_sources(mutated_file: Path) -> dict[str, str]:
    source = mutated_file.read_text("utf-8")
    lines = source.splitlines()
    out: dict[str, str] = {}
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and "__mutmut_" in node.name:
            out[node.name] = "\n".join(lines[node.lineno - 1 : node.end_lineno])
    return out


def _readable(function: str) -> str:
    # mutmut names x_func__mutmut_3 and xǁClassǁmethod__mutmut_3
    name = function.rsplit("__mutmut_", 1)[0]
    if name.startswith("xǁ"):
        return ".".join(part for part in name[2:].split("ǁ") if part)
    return name[2:] if name.startswith("x_") else name


def mutant_id(key: str, functions: dict[str, str]) -> str:
    """`function: old -> new` for mutmut's key (module.x_func__mutmut_N)."""
    function = key.rsplit(".", 1)[1]
    base = function.rsplit("__mutmut_", 1)[0]
    orig = functions.get(base + "__mutmut_orig", "").splitlines()[1:]
    mutated = functions.get(function, "").splitlines()[1:]
    removed, added = [], []
    for line in difflib.ndiff(orig, mutated):
        if line.startswith("- "):
            removed.append(" ".join(line[2:].split()))
        elif line.startswith("+ "):
            added.append(" ".join(line[2:].split()))
    return f"{_readable(function)}: {' / '.join(removed) or '-'} -> {' / '.join(added) or '-'}"


def _workdir(mod: SafetyModule, base: Path) -> Path:
    work = base / "checkout"
    for item in COPY:
        src = ROOT / item
        if src.is_dir():
            shutil.copytree(
                src,
                work / item,
                ignore=shutil.ignore_patterns("__pycache__", ".hypothesis", "*.so"),
            )
        elif src.exists():
            work.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, work / item)
    config = {
        "source_paths": ["can_gateway"],
        "only_mutate": [mod.path],
        "also_copy": [c for c in COPY if (ROOT / c).is_dir() and c != "can_gateway"],
        "pytest_add_cli_args": ["-p", "no:cacheprovider", "--hypothesis-seed=0", "-q"],
        "pytest_add_cli_args_test_selection": list(mod.tests),
        "use_setproctitle": False,
    }
    lines = ["", "[tool.mutmut]"] + [f"{k} = {json.dumps(v)}" for k, v in config.items()]
    with (work / "pyproject.toml").open("a", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
    return work


def run_module(
    name: str,
    seconds: float,
    equivalents: dict[str, str],
    keep: Path | None,
    patterns: list[str] | None = None,
) -> dict[str, Any]:
    mod = MODULES[name]
    base = Path(tempfile.mkdtemp(prefix=f"mutation-{name}-"))
    started = time.monotonic()
    try:
        work = _workdir(mod, base)
        env = dict(os.environ)
        # mutmut puts its mutants/ copy first on sys.path and takes the checkout off it;
        # a PYTHONPATH to any checkout would shadow the mutants.
        env.pop("PYTHONPATH", None)
        env["HYPOTHESIS_STORAGE_DIRECTORY"] = str(base / "hypothesis")
        log = (base / "mutmut.log").open("w")
        proc = subprocess.Popen(
            [sys.executable, "-m", "mutmut", "run", "--max-children", "1", *(patterns or [])],
            cwd=work,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        complete = True
        try:
            rc = proc.wait(timeout=max(seconds, 1.0))
        except subprocess.TimeoutExpired:
            complete = False
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            rc = 0
        log.close()
        meta_path = work / "mutants" / (mod.path + ".meta")
        if rc != 0 or not meta_path.exists():
            tail = (base / "mutmut.log").read_text(errors="replace")[-3000:]
            raise SystemExit(f"mutmut failed on {name} (exit {rc}):\n{tail}")
        meta = json.loads(meta_path.read_text())
        functions = _function_sources(work / "mutants" / mod.path)
        counts = dict.fromkeys(
            ("killed", "survived", "equivalent", "timeout", "no_tests", "not_checked", "other"), 0
        )
        survivors: list[str] = []
        seen_equivalent: set[str] = set()
        keys = meta["exit_code_by_key"]
        if patterns:
            keys = {k: c for k, c in keys.items() if any(fnmatch.fnmatch(k, p) for p in patterns)}
        for key, code in sorted(keys.items()):
            if code is None:
                counts["not_checked"] += 1
                continue
            if code in KILLED_CODES or code in TIMEOUT_CODES:
                counts["killed"] += 1
                counts["timeout"] += code in TIMEOUT_CODES
                continue
            mid = mutant_id(key, functions)
            if mid in equivalents:
                counts["equivalent"] += 1
                seen_equivalent.add(mid)
                continue
            if code in SURVIVED_CODES or code in NO_TESTS_CODES:
                counts["survived"] += 1
                counts["no_tests"] += code in NO_TESTS_CODES
                survivors.append(mid + ("  [no test reaches it]" if code in NO_TESTS_CODES else ""))
            else:  # suspicious, segfault, type check: the tests noticed something
                counts["other"] += 1
                counts["killed"] += 1
        decided = counts["killed"] + counts["survived"]
        result: dict[str, Any] = {
            **counts,
            "score": round(counts["killed"] / decided, 4) if decided else 1.0,
            "total": len(keys),
            "functions": patterns or "all",
            "seconds": round(time.monotonic() - started, 1),
            "complete": complete and counts["not_checked"] == 0,
            "survivors": survivors,
            "stale_equivalents": sorted(set(equivalents) - seen_equivalent)
            if complete and not patterns
            else [],
        }
        if keep is not None:
            shutil.copytree(work / "mutants", keep / name, dirs_exist_ok=True)
        return result
    finally:
        shutil.rmtree(base, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--module", action="append", choices=sorted(MODULES), help="repeatable")
    ap.add_argument("--changed-since", metavar="REV", help="only modules changed since REV")
    ap.add_argument("--max-seconds", type=float, default=None, help="time budget for the run")
    ap.add_argument("--fail-under", type=float, default=0.95)
    ap.add_argument(
        "--baseline",
        type=Path,
        help="JSON {module: score}: fail only when a module scores below its baseline "
        "(a ratchet for CI while survivors remain); without it any unlisted survivor fails",
    )
    ap.add_argument("--keep", type=Path, help="copy mutmut's mutants/ dir here (for `show`)")
    args = ap.parse_args(argv)

    names = args.module or list(MODULES)
    selected: dict[str, list[str] | None] = dict.fromkeys(names)
    if args.changed_since:
        changed = changed_modules(args.changed_since)
        names = [n for n in names if n in changed]
        everything = {"tests/mutation_equivalent.toml", "tools/mutation.py"} & set(
            _git("diff", "--name-only", args.changed_since, "--").split()
        )
        selected = {
            n: None if everything else changed_functions(args.changed_since, n) for n in names
        }
        names = [n for n in names if selected[n] != []]
        for n in names:
            what = "all functions" if selected[n] is None else ", ".join(selected[n] or [])
            print(f"changed since {args.changed_since}: {n} ({what})")
        if not names:
            print(f"changed since {args.changed_since}: no safety module")
    equivalents = load_equivalents()
    baseline = json.loads(args.baseline.read_text()) if args.baseline else None
    deadline = time.monotonic() + args.max_seconds if args.max_seconds else None
    results: dict[str, Any] = {}
    failed = False
    for name in names:
        left = deadline - time.monotonic() if deadline else 24 * 3600.0
        if left <= 5:
            print(f"{name}: not run, time budget spent")
            results[name] = {"complete": False, "skipped": "time budget"}
            continue
        res = run_module(name, left, equivalents.get(name, {}), args.keep, selected.get(name))
        results[name] = res
        print(
            f"{name}: killed {res['killed']} survived {res['survived']} equivalent "
            f"{res['equivalent']} score {res['score']:.3f} ({res['total']} mutants, "
            f"{res['seconds']} s{'' if res['complete'] else ', cut short'})"
        )
        for s in res["survivors"]:
            print(f"  survived: {s}")
        for s in res["stale_equivalents"]:
            print(f"  listed as equivalent but not produced any more: {s}")
        if baseline is not None and not res["complete"]:
            print("  cut short by the time budget: not judged")
        elif baseline is not None:
            floor = baseline.get(name, args.fail_under)
            if res["score"] < floor - 0.005:
                print(f"  score {res['score']:.3f} is under the baseline {floor:.3f}")
                failed = True
        elif res["survivors"] or res["score"] < args.fail_under:
            failed = True
    return finish_report(args.json, "modules", results, failed)


if __name__ == "__main__":
    raise SystemExit(main())
