"""A compiled copy of can_gateway beside the checkout, for the native test and the benchmark.

    .venv/bin/python tools/native_build.py [DIR]     # prints DIR (default build/native)

Copies the package into DIR and compiles setup.py's NATIVE_MODULES there with mypyc
(`CAN_GATEWAY_NATIVE=1 setup.py build_ext --inplace`, about 2.5 min on the build box),
so `PYTHONPATH=DIR` runs the compiled modules while the checkout stays pure Python:
a compiled module never shadows a source file that was edited since. DIR is rebuilt
only when the sources (or mypy) changed. Needs mypy, gcc and the Python headers.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAMP = ".source-sha256"


def native_modules() -> list[str]:
    """setup.py's list (setup.py runs setup() only as __main__)."""
    namespace: dict[str, object] = {"__name__": "native_build"}
    exec(compile((ROOT / "setup.py").read_text(), "setup.py", "exec"), namespace)
    modules = namespace["NATIVE_MODULES"]
    assert isinstance(modules, list)
    return [str(m) for m in modules]


def source_hash() -> str:
    digest = hashlib.sha256(importlib.metadata.version("mypy").encode())
    files = sorted((ROOT / "can_gateway").rglob("*.py")) + [
        ROOT / "setup.py",
        ROOT / "pyproject.toml",
    ]
    for path in files:
        digest.update(str(path.relative_to(ROOT)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def compiled_paths(directory: Path) -> list[Path]:
    """The extension module of each native module in `directory` (missing ones left out)."""
    out = []
    for module in native_modules():
        stem = directory / module.removesuffix(".py")
        out += sorted(stem.parent.glob(stem.name + ".cpython-*.so"))
    return out


def build(directory: Path) -> Path:
    """`directory` with a compiled copy of the package (built unless up to date)."""
    directory = directory.resolve()
    wanted = source_hash()
    stamp = directory / STAMP
    fresh = stamp.exists() and stamp.read_text() == wanted
    if fresh and len(compiled_paths(directory)) == len(native_modules()):
        return directory
    if directory.exists():
        shutil.rmtree(directory)
    directory.mkdir(parents=True)
    shutil.copytree(
        ROOT / "can_gateway",
        directory / "can_gateway",
        ignore=shutil.ignore_patterns("__pycache__"),
    )
    for name in ("setup.py", "pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, directory / name)
    for name in ("dbc", "models"):  # can_gateway.paths finds them beside the package
        (directory / name).symlink_to(ROOT / name)
    env = dict(os.environ, CAN_GATEWAY_NATIVE="1")
    result = subprocess.run(
        [sys.executable, "setup.py", "build_ext", "--inplace"],
        cwd=directory,
        env=env,
        capture_output=True,
        text=True,
    )
    if result.returncode != 0:
        tail = "\n".join((result.stdout + result.stderr).splitlines()[-30:])
        raise SystemExit(f"native build failed in {directory}:\n{tail}")
    built = compiled_paths(directory)
    if len(built) != len(native_modules()):
        raise SystemExit(f"native build: {len(built)} of {len(native_modules())} modules compiled")
    stamp.write_text(wanted)
    return directory


def main() -> int:
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "build" / "native"
    print(build(target))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
