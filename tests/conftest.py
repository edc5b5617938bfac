"""Shared test set-up: every test starts from the same random state, so results never depend on order."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _seed_everything():
    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)
    yield


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory):
    """A small demonstration store (handover, 3 + 3 training and 1 + 1 validation episodes, 32 x 32)."""
    from biroad.data import CollectConfig, collect

    out = tmp_path_factory.mktemp("tiny_store")
    collect(
        CollectConfig(tasks=("handover",), out=out, train_episodes=3, val_episodes=1, image_size=32), progress=False
    )
    return out


@pytest.fixture(scope="session")
def tiny_run(tiny_store, tmp_path_factory):
    """A debug-preset flow actor trained for 2 steps on ``tiny_store`` (its run folder; read it, never write)."""
    return _tiny_train(tiny_store, tmp_path_factory.mktemp("tiny_run") / "r")


@pytest.fixture(scope="session")
def tiny_biroad_run(tiny_store, tmp_path_factory):
    """As ``tiny_run``, the flow actor + BiRoAD."""
    return _tiny_train(tiny_store, tmp_path_factory.mktemp("tiny_biroad_run") / "r", biroad="biroad")


def _tiny_train(store, out, **overrides):
    from biroad.data import store_path
    from biroad.train import TrainConfig, train

    return train(
        TrainConfig(
            data=str(store_path(store, "train")),
            out=str(out),
            preset="debug",
            policy_overrides=overrides,
            composition="3_3",
            steps=2,
            batch_size=4,
            progress=False,
        )
    )
