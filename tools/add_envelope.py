"""Add (or refresh) the `input_envelope` of model sidecars from the data they were trained on.

For models exported before the envelope existed. Each sidecar's
`training.data` says what the training pool was (cycles, seed, drivers, label
noise of can_gateway.sim.simulate); this re-simulates that pool and fits the
envelope as `export` does for a new model (can_gateway.train.dataset.
training_envelope). Every other key of the sidecar stays as it is; the sidecar's
sha256 is of the .onnx, which is not touched. Reproducible: same simulator,
same sidecar in, same envelope out.

    .venv/bin/python tools/add_envelope.py models/*.onnx.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def envelope_for_sidecar(sidecar: dict[str, Any]) -> dict[str, Any]:
    from can_gateway.core.ood import SIDECAR_KEY
    from can_gateway.sim import simulate
    from can_gateway.train.dataset import Recording, simulator_fingerprint, training_envelope

    data = sidecar.get("training", {}).get("data", {})
    pool = data.get("pool")
    if not isinstance(pool, dict) or not {"cycles", "seed", "drivers"} <= pool.keys():
        raise ValueError("its training.data.pool does not say cycles, seed and drivers")
    fingerprint = simulator_fingerprint()
    trained_on = data.get("simulator_fingerprint")
    source = (
        f"training pool re-simulated: {pool['cycles']} cycles, seed {pool['seed']},"
        f" drivers {', '.join(pool['drivers'])}, simulator {fingerprint}"
    )
    if trained_on != fingerprint:
        source += f" (the model was trained on simulator {trained_on}: nearest available data)"
    result = simulate(
        int(pool["cycles"]),
        int(pool["seed"]),
        drivers=tuple(pool["drivers"]),
        label_noise=float(pool.get("label_noise", 0.0)),
    )
    envelope = training_envelope(Recording.from_simulation(result), source)
    assert SIDECAR_KEY == "input_envelope"
    return envelope


def main(argv: list[str] | None = None) -> int:
    from can_gateway.core.ood import SIDECAR_KEY

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sidecars", nargs="+", type=Path, help="models/NAME.onnx.json files")
    args = parser.parse_args(argv)
    status = 0
    for path in args.sidecars:
        try:
            sidecar = json.loads(path.read_text())
            sidecar[SIDECAR_KEY] = envelope_for_sidecar(sidecar)
        except (OSError, ValueError) as exc:
            print(f"{path}: not changed: {exc}", file=sys.stderr)
            status = 1
            continue
        # Same layout as model.write_sidecar: indent 2, key order kept, the envelope last.
        path.write_text(json.dumps(sidecar, indent=2, sort_keys=False) + "\n")
        fitted = sidecar[SIDECAR_KEY]["fitted_on"]
        print(f"{path}: input_envelope from {fitted['samples']} samples ({fitted['source']})")
    return status


if __name__ == "__main__":
    sys.exit(main())
