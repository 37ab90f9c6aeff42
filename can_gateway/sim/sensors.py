"""Sensor model: first-order lag, noise, dead band, clipping and quantisation to the DBC.

What the bus carries is what the sensors and ECUs measure, not the physics:
pressure transducers behind hoses lag by a few tens of ms and see pump ripple;
the speed comes from the motor speed sensor, lags more and cannot resolve a
crawl; every value is clipped to the signal's DBC range and rounded to its DBC
resolution, so `signals` equals what a receiver decodes from the bus log.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S, SIGNAL_MESSAGE

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SensorSpec:
    tau_s: float  # first-order lag time constant
    noise_sd: float  # white noise in signal units
    dead_band: float = 0.0  # |value| below this reads 0


SENSORS: dict[str, SensorSpec] = {
    "BucketCylPressureDiff": SensorSpec(0.03, 1.5),
    "VehicleSpeed": SensorSpec(0.10, 0.03, dead_band=0.1),
    "DirectionSelector": SensorSpec(0.0, 0.0),
    "DriveCircuitPressureDiff": SensorSpec(0.04, 3.0),
    "BoomCylPressureDiff": SensorSpec(0.03, 1.5),
}


@dataclass(frozen=True, slots=True)
class SignalLimits:
    scale: float
    minimum: float
    maximum: float


@lru_cache(maxsize=1)
def dbc_limits() -> dict[str, SignalLimits]:
    """Resolution and range of each input signal, read from the shipped DBC."""
    from can_gateway.adapters.codec import Codec

    codec = Codec()
    limits = {}
    for name in INPUT_SIGNALS:
        signal = codec.message(SIGNAL_MESSAGE[name]).get_signal_by_name(name)
        limits[name] = SignalLimits(
            float(signal.scale),
            float(signal.minimum if signal.minimum is not None else -np.inf),
            float(signal.maximum if signal.maximum is not None else np.inf),
        )
    return limits


def first_order_lag(x: FloatArray, tau_s: float, period_s: float = SAMPLE_PERIOD_S) -> FloatArray:
    """Causal y += a (x - y) along axis 0, started at x[0]; computed in blocks (no per-sample loop)."""
    data = np.asarray(x, dtype=np.float64)
    if tau_s <= 0 or len(data) == 0:
        return data.copy()
    alpha = period_s / (tau_s + period_s)
    block = 64
    k = np.arange(block)
    decay = (1.0 - alpha) ** (k[:, None] - k[None, :])
    kernel = np.where(
        k[:, None] >= k[None, :], alpha * decay, 0.0
    )  # y_blk = kernel @ x_blk + carry
    carry_gain = (1.0 - alpha) ** (k + 1)
    n = len(data)
    pad = (-n) % block
    flat = data.reshape(n, -1)
    padded = np.concatenate([flat, np.repeat(flat[-1:], pad, axis=0)])
    blocks = padded.reshape(-1, block, flat.shape[1])
    forced = np.einsum("ij,bjc->bic", kernel, blocks)
    out = np.empty_like(blocks)
    y = flat[0].copy()
    for b in range(len(blocks)):
        out[b] = forced[b] + carry_gain[:, None] * y
        y = out[b, -1]
    return out.reshape(-1, flat.shape[1])[:n].reshape(data.shape)


def quantise(values: FloatArray, limits: SignalLimits) -> FloatArray:
    clipped = np.clip(values, limits.minimum, limits.maximum)
    return np.round(clipped / limits.scale) * limits.scale


def measure(physical: FloatArray, rng: np.random.Generator) -> FloatArray:
    """(N, 5) noise-free physical signals in INPUT_SIGNALS order -> sensor readings."""
    limits = dbc_limits()
    out = np.empty_like(physical)
    for i, name in enumerate(INPUT_SIGNALS):
        spec = SENSORS[name]
        column = first_order_lag(physical[:, i], spec.tau_s)
        if spec.noise_sd > 0:
            column = column + rng.normal(0.0, spec.noise_sd, len(column))
        if spec.dead_band > 0:
            column = np.where(np.abs(column) < spec.dead_band, 0.0, column)
        out[:, i] = quantise(column, limits[name])
    return out
