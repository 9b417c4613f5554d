"""``make demo``'s job, end to end on real parts: the labeler on the built-in problems, then
cap-generate on Ray, cap-train with MLflow and the registry, and predictions."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from mlflow import MlflowClient
from ray_fixtures import ray_session

from capgen.shards import validate_dataset
from workflows import demo
from workflows.config import DemoConfig

__all__ = ["ray_session"]  # fixture, re-exported for pytest


@pytest.mark.slow
def test_demo_runs_the_pipeline_in_miniature_and_resumes(ray_session: str, tmp_path: Path) -> None:
    cfg = DemoConfig(out_dir=str(tmp_path), train_samples=100, test_samples=40)
    stream = io.StringIO()
    results = demo.run(cfg, stream)
    text = stream.getvalue()
    standing = results[0]
    assert standing.captured is True  # the first built-in case: standing still
    for step in ("1/4", "2/4 cap-generate", "3/4 cap-train", "4/4 capture probabilities"):
        assert step in text
    for split in ("train", "test"):
        assert validate_dataset(tmp_path / "data" / split / "zero_step") == []
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri, uri)
    champion = client.get_model_version_by_alias("capturability-zero_step", "champion")
    assert str(champion.version) == "1"
    assert {e.name for e in client.search_experiments()} >= {"capgen", "captrain"}
    # The prediction table lists the zero-step cases with both models' probabilities.
    table = text.split("4/4 capture probabilities")[1]
    assert "standing still" in table and "shipped model" in table
    row = next(line for line in table.splitlines() if line.startswith("standing still"))
    assert len(row.split()) == 5 and "-" not in row.split()[3:]  # champion and shipped given

    # A rerun labels nothing again: every shard is kept.
    again = io.StringIO()
    demo.run(cfg, again)
    assert "0 shards labelled, 1 kept" in again.getvalue()


def test_demo_refuses_too_few_samples_naming_the_field(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"train_samples: 10 is too few"):
        demo.run(DemoConfig(out_dir=str(tmp_path), train_samples=10), io.StringIO())
