"""Training pipeline on the synthetic stand-in: split by cycle and driver, train-only statistics, loss falls."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from train_standin import DRIVER_PROFILES, simulate  # noqa: E402

from can_gateway.train.dataset import DataConfig, build_split, load_recordings, split_cycles  # noqa: E402
from can_gateway.train.fit import TrainConfig, predict_proba, train_model  # noqa: E402
from can_gateway.train.metrics import summary  # noqa: E402
from can_gateway.train.models import ModelConfig  # noqa: E402

pytestmark = pytest.mark.torch

CFG = DataConfig(pool_cycles=10, test_cycles=2, heldout_cycles=2, seed=3)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    return load_recordings(CFG, tmp_path_factory.mktemp("cache"), simulate=simulate)


def test_heldout_driver_is_absent_from_the_pool(recordings) -> None:  # type: ignore[no-untyped-def]
    novice = DRIVER_PROFILES.index("novice")
    assert novice not in set(recordings.pool.driver.tolist())
    assert novice not in set(recordings.test_seeds.driver.tolist())
    assert set(recordings.heldout_driver.driver.tolist()) == {novice}


def test_cycles_split_80_20_without_overlap() -> None:
    train, val = split_cycles(np.repeat(np.arange(20), 5), 0.2, seed=1)
    assert len(val) == 4 and len(train) == 16
    assert not train & val
    assert split_cycles(np.arange(20), 0.2, seed=1) == (train, val)  # fixed seed, same split


def test_windows_never_span_train_and_validation(recordings) -> None:  # type: ignore[no-untyped-def]
    data = build_split(recordings, CFG, window=15)
    train_cycles = set(data.train.cycle.tolist())
    val_cycles = set(data.val.cycle.tolist())
    assert train_cycles and val_cycles and not train_cycles & val_cycles
    # every window's samples come from its split's cycles: the first sample's cycle is in the split too
    pool = recordings.pool
    t_index = {t: i for i, t in enumerate(pool.t)}
    first_cycles = {int(pool.cycle[t_index[t] - 14]) for t in data.val.t}
    assert first_cycles <= val_cycles


def test_normalisation_comes_from_training_cycles_only(recordings) -> None:  # type: ignore[no-untyped-def]
    data = build_split(recordings, CFG, window=9)
    # the last sample of every training window, un-normalised, has the stored statistics' mean
    # only if the statistics came from training samples: check against a fit on all pool samples
    from can_gateway.core.features import Normaliser, filtered_inputs

    pool_all = Normaliser.fit(filtered_inputs(recordings.pool.signals, 0.1))
    assert data.spec.normaliser != pool_all
    mean_last = data.train.x[:, -1, :].mean(axis=0)
    assert np.all(
        np.abs(mean_last) < 0.1
    )  # training windows are centred by the training statistics


def test_tiny_training_reduces_loss_and_learns(recordings) -> None:  # type: ignore[no-untyped-def]
    data = build_split(recordings, CFG, window=9)
    res = train_model(
        ModelConfig(arch="crdnn_2lstm", window=9),
        data.train,
        data.val,
        TrainConfig(max_epochs=4, lr=3e-3, seed=0),
        progress=False,
    )
    costs = [h["train_cost"] for h in res.history]
    assert costs[-1] < 0.6 * costs[0], costs
    assert min(h["val_cost"] for h in res.history) < res.history[0]["val_cost"]
    ws = data.tests["test_seeds"]
    acc = summary(ws.y, predict_proba(res.model, ws.x).argmax(axis=1))["accuracy"]
    assert acc > 0.85  # chance level for 73 % travel would be 0.73
    # same seed, same result
    again = train_model(
        ModelConfig(arch="crdnn_2lstm", window=9),
        data.train,
        data.val,
        TrainConfig(max_epochs=1, lr=3e-3, seed=0),
        False,
    )
    assert again.history[0]["train_cost"] == pytest.approx(res.history[0]["train_cost"], rel=1e-6)


def test_early_stopping_restores_the_best_epoch(recordings, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    data = build_split(recordings, CFG, window=9)
    # a huge learning rate makes the validation cost go up: training must stop and keep the best weights
    res = train_model(
        ModelConfig(arch="dnn", window=9),
        data.train,
        data.val,
        TrainConfig(max_epochs=30, lr=0.5, lr_decay=1.0, patience=2, seed=0),
        progress=False,
    )
    assert len(res.history) < 30 and "early stop" in res.stop_reason
    best = min(res.history, key=lambda h: h["val_cost"])
    assert res.best_epoch == best["epoch"]


def test_the_split_carries_the_envelope_of_its_training_pool(recordings) -> None:  # type: ignore[no-untyped-def]
    from can_gateway.core.ood import InputEnvelope

    data = build_split(recordings, CFG, window=9)
    envelope = InputEnvelope.from_dict(data.input_envelope)
    assert data.input_envelope["fitted_on"]["samples"] == len(recordings.pool)
    from can_gateway.core.signals import INPUT_SIGNALS

    boom = np.abs(recordings.pool.signals[:, INPUT_SIGNALS.index("BoomCylPressureDiff")])
    assert envelope.level_limits["BoomCylPressureDiff"] > np.quantile(boom, 0.99)
