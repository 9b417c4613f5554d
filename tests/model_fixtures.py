"""A small capturability model trained for real into a fresh MLflow store, for the tests of
inference, shipping and registration (no mocks: synthetic capgen-format shards, ``cap-train``)."""

from __future__ import annotations

from pathlib import Path

from captrain.synthetic import write_synthetic_dataset
from workflows import train as train_cli
from workflows.config import MlflowConfig, TrainConfig


def train_small_champion(root: Path, seed: int) -> tuple[str, train_cli.MotionOutcome]:
    """Train a 2 x 16 zero-step model on 300 synthetic samples (tested on 100 more) into
    ``sqlite:///<root>/mlflow.db``, registered as ``capturability-zero_step`` v1 and champion;
    returns the tracking URI and the training outcome."""
    write_synthetic_dataset(root / "train", samples=300, seed=seed, shard_size=150)
    write_synthetic_dataset(root / "test", samples=100, seed=seed + 1, shard_size=100)
    uri = f"sqlite:///{root / 'mlflow.db'}"
    cfg = TrainConfig(
        data=str(root / "train"),
        test_data=str(root / "test"),
        hidden=[16, 16],
        learning_rate=3e-3,
        batch_size=64,
        max_epochs=15,
        accuracy_floor=0.0,
        min_test_samples=50,
        mlflow=MlflowConfig(tracking_uri=uri, experiment="captrain"),
    )
    (outcome,) = train_cli.run(cfg)
    assert outcome.promotion is not None and outcome.promotion.promoted
    return uri, outcome
