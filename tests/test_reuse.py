"""Reusing the labels of a smaller iteration budget (``cap-generate reuse=DIR``): the result is
the dataset a full labelling with the larger budget gives; what cannot be reused is refused.

Real Ray, the real Talos labeler and the default sampler (one-step foot problems: rows that
are copied, tried at earlier touch-down times and labelled again; the test asserts it saw
each).
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import mlflow
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
from ray_fixtures import ray_session, standin_sampler

from capgen.generation import GenerationError, GenerationSettings, config_hash, generate
from capgen.generation import default_featuriser as featuriser_of
from capgen.reuse import ReuseError, StoredLabel, check_reusable, reuse_action
from capgen.robot import load_robot_config
from capgen.shards import (
    MANIFEST_NAME,
    file_sha256,
    read_manifest,
    validate_dataset,
    write_shard_atomic,
)
from workflows import generate as generate_cli
from workflows import validate as validate_cli
from workflows.config import GenerateConfig, MlflowConfig

__all__ = ["ray_session"]  # fixture, re-exported for pytest

TALOS = load_robot_config("talos")
LABELS = ["sample_id", "captured", "reason", "touchdown_s"]
TIMES = (0.2, 0.4, 0.6)
#: Labeler v7's iteration budget (smaller than the default).
SMALL = {"max_iterations": 5, "torque_slack": 1.1, "consensus_slack": 2.0}


def _foot(
    budget: dict[str, Any] | None = None, samples: int = 6, shard_size: int = 2
) -> GenerationSettings:
    """One-step foot samples (seed 21) with ``budget`` (default: the default budget), labelled
    without labeler v10's swing-weight retries, which reuse refuses (see the test below)."""
    settings = GenerationSettings("one_step_foot", samples, 21, TALOS, shard_size=shard_size)
    optimizer = replace(settings.capture.optimizer, **(budget or {}))
    capture = replace(settings.capture, optimizer=optimizer, foot_swing_retry_weights=())
    return replace(settings, capture=capture)


def _labels(out: Path, motion: str = "one_step_foot") -> pa.Table:
    table = pads.dataset(out / motion, format="parquet").to_table(columns=LABELS)
    return table.sort_by("sample_id")


@pytest.mark.parametrize(
    ("captured", "reason", "touchdown_s", "action"),
    [
        (False, "dynamics_infeasible", None, "copy"),
        (False, "initial_state_unreachable", None, "copy"),
        (False, "torque_limit", None, "relabel"),
        (False, "no_consensus", None, "relabel"),
        (False, "kinematics_unreachable", None, "relabel"),
        (None, "dynamics_not_converged", None, "relabel"),
        (True, "captured", 0.2, "copy"),
        (True, "captured", 0.4, "earlier"),
        (True, "captured", 0.6, "earlier"),
        (True, "captured", None, "copy"),  # zero-step
    ],
)
def test_what_a_larger_budget_must_label_again(
    captured: bool | None, reason: str, touchdown_s: float | None, action: str
) -> None:
    assert reuse_action(StoredLabel(captured, reason, touchdown_s, 1.0), TIMES) == action


def test_only_a_larger_budget_and_the_sample_count_may_differ_from_the_source() -> None:
    source = {"settings": json.loads(json.dumps(asdict(_foot(SMALL))))}  # as a manifest has it
    check_reusable(source, asdict(_foot(SMALL)), "src")
    check_reusable(source, asdict(_foot()), "src")  # the default budget is larger
    check_reusable(source, asdict(_foot({**SMALL, "max_iterations": 6})), "src")
    check_reusable(source, asdict(_foot(SMALL, samples=8)), "src")
    with pytest.raises(ReuseError, match=r"capture\.optimizer\.max_iterations=5, this run has 4"):
        check_reusable(source, asdict(_foot({**SMALL, "max_iterations": 4})), "src")
    with pytest.raises(
        ReuseError, match=r"tol_touchdown=0\.01.*no cap-generate setting.*checkout that made"
    ):
        check_reusable(source, asdict(_foot({**SMALL, "tol_touchdown": 0.02})), "src")
    with pytest.raises(ReuseError, match=r"capture\.dt=0\.1.*set cap-generate's dt as the source"):
        check_reusable(
            source,
            asdict(replace(_foot(SMALL), capture=replace(_foot(SMALL).capture, dt=0.05))),
            "src",
        )
    small = _foot(SMALL)
    other = replace(small, capture=replace(small.capture, touchdown_times=(0.2, 0.4)))
    with pytest.raises(
        ReuseError,
        match=r"capture\.touchdown_times=\[0\.2, 0\.4, 0\.6\], this run has \[0\.2, 0\.4\]",
    ):
        check_reusable(source, asdict(other), "src")
    with pytest.raises(ReuseError, match="seed=21"):
        check_reusable(source, asdict(replace(small, seed=3)), "src")
    no_exit = _foot({**SMALL, "early_exit": False})
    with pytest.raises(ReuseError, match="early_exit=False"):
        check_reusable({"settings": json.loads(json.dumps(asdict(no_exit)))}, asdict(no_exit), "s")


def _tamper(motion_dir: Path, index: int, row: int, **values: object) -> None:
    """Change one row's label columns in a source shard, the manifest updated to match (as
    if the source's labeler had said so)."""
    path = motion_dir / f"part-{index:05d}.parquet"
    table = pq.read_table(path)
    for name, value in values.items():
        column = table.column(name).to_pylist()
        column[row] = value
        position = table.schema.get_field_index(name)
        field = table.schema.field(name)
        table = table.set_column(position, field, pa.array(column, type=field.type))
    written = write_shard_atomic(table, path)
    manifest = read_manifest(motion_dir)
    for entry in manifest["shards"]:
        if entry["index"] == index:
            entry["sha256"] = written.sha256
    (motion_dir / MANIFEST_NAME).write_text(json.dumps(manifest))


def test_a_foot_dataset_with_swing_weight_retries_is_not_reused() -> None:
    """A v10 foot capture may be a retry's, and the shard does not say: a larger budget at
    the first weight could capture at another touch-down, so the copy would not be exact."""
    retrying = _foot(SMALL)
    retrying = replace(
        retrying, capture=replace(retrying.capture, foot_swing_retry_weights=(100.0,))
    )
    source = {"settings": json.loads(json.dumps(asdict(retrying)))}
    with pytest.raises(ReuseError, match=r"foot_swing_retry_weights.*without reuse"):
        check_reusable(source, asdict(retrying), "src")
    # a palm dataset never retries: the setting does not stand in its way
    palm = replace(retrying, motion="one_step_palm_same")
    check_reusable({"settings": json.loads(json.dumps(asdict(palm)))}, asdict(palm), "src")


def test_reuse_gives_the_dataset_a_full_labelling_gives(ray_session: str, tmp_path: Path) -> None:
    generate([_foot(SMALL, samples=12, shard_size=4)], tmp_path / "small", progress=False)
    source = tmp_path / "small" / "one_step_foot"
    stored = _labels(tmp_path / "small").to_pylist()
    actions = [
        reuse_action(StoredLabel(r["captured"], r["reason"], r["touchdown_s"], 0.0), TIMES)
        for r in stored
    ]
    # shard 0: a row the source "called" torque_limit is labelled again, the rest as they are
    assert actions[:4] == ["copy", "earlier", "earlier", "copy"], f"seed 21 changed: {actions}"
    _tamper(source, 0, 1, captured=False, reason="torque_limit", touchdown_s=None)
    # shard 1: its first copied row is checked; a wrong stored label is caught, and then the
    # shard's other copies are not trusted either
    first = actions[4:8].index("copy")
    was = stored[4 + first]["reason"]
    other = "initial_state_unreachable"
    wrong = "dynamics_infeasible" if was == other else other
    _tamper(source, 1, first, captured=False, reason=wrong, touchdown_s=None)
    # shard 2: missing from the source, so labelled in full
    (source / "part-00002.parquet").unlink()
    with pytest.warns(RuntimeWarning, match="1 reused label.* disagreed"):
        summary = generate(
            [_foot(samples=12, shard_size=4)], tmp_path / "big", progress=False,
            reuse=tmp_path / "small",
        )  # fmt: skip
    generate([_foot(samples=12, shard_size=4)], tmp_path / "fresh", progress=False)
    assert validate_dataset(tmp_path / "big") == []
    assert _labels(tmp_path / "big").equals(_labels(tmp_path / "fresh"))
    assert not _labels(tmp_path / "small").equals(_labels(tmp_path / "fresh"))
    manifest = read_manifest(tmp_path / "big" / "one_step_foot")
    fresh = read_manifest(tmp_path / "fresh" / "one_step_foot")
    assert manifest["config_hash"] == summary.motions[0].config_hash == fresh["config_hash"]
    reuse = manifest["reuse"]
    assert reuse["source"] == str(source.resolve())
    assert reuse["rows_labelled_in_full"] == 4
    zero, one, two = (s["reuse"] for s in manifest["shards"])
    assert two is None
    assert zero == {"copied": 1, "checked": 1, "earlier": 1, "relabelled": 1, "mismatches": 0}
    # after a mismatch no stored label is kept: nothing copied, no stored capture kept
    assert one["mismatches"] == 1 and one["copied"] == 0 and one["relabelled"] >= 2
    for counts in (zero, one):
        assert sum(counts[k] for k in ("copied", "checked", "earlier", "relabelled")) == 4
    # resumed, with reuse or without, the kept shards keep their counts and their source
    again = generate(
        [_foot(samples=12, shard_size=4)], tmp_path / "big", progress=False,
        reuse=tmp_path / "small",
    )  # fmt: skip
    assert again.motions[0].skipped == (0, 1, 2)
    assert read_manifest(tmp_path / "big" / "one_step_foot")["reuse"] == reuse
    generate([_foot(samples=12, shard_size=4)], tmp_path / "big", progress=False)
    assert read_manifest(tmp_path / "big" / "one_step_foot")["reuse"] == reuse


def test_a_source_that_cannot_be_reused_is_refused(ray_session: str, tmp_path: Path) -> None:
    zero = GenerationSettings("zero_step", 4, 3, TALOS, shard_size=2)
    generate([zero], tmp_path / "src", sampler=standin_sampler(), progress=False)
    smaller = replace(
        zero,
        capture=replace(zero.capture, optimizer=replace(zero.capture.optimizer, max_iterations=4)),
    )
    with pytest.raises(ReuseError, match=r"max_iterations=20, this run has 4"):
        generate([smaller], tmp_path / "out", sampler=standin_sampler(), progress=False,
                 reuse=tmp_path / "src")  # fmt: skip
    with pytest.raises(GenerationError, match="is this run's own folder"):
        generate([zero], tmp_path / "src", sampler=standin_sampler(), progress=False,
                 reuse=tmp_path / "src")  # fmt: skip
    with pytest.raises(GenerationError, match=r"reuse: .*no manifest"):
        generate([zero], tmp_path / "out2", sampler=standin_sampler(), progress=False,
                 reuse=tmp_path / "nothing")  # fmt: skip
    # another seed samples other problems under the same ids: refused by the settings
    with pytest.raises(ReuseError, match="seed=3"):
        generate([replace(zero, seed=4)], tmp_path / "out3", sampler=standin_sampler(),
                 progress=False, reuse=tmp_path / "src")  # fmt: skip
    # another sampler: the source's config hash, recomputed with it, differs
    with pytest.raises(GenerationError, match="sampled or featurised otherwise"):
        generate([zero], tmp_path / "out4", progress=False, reuse=tmp_path / "src")
    # several motions: every source is checked before any folder is written
    foot = GenerationSettings("one_step_foot", 4, 3, TALOS, shard_size=2)
    with pytest.raises(GenerationError, match=r"reuse: .*no manifest"):
        generate([zero, foot], tmp_path / "out5", sampler=standin_sampler(), progress=False,
                 reuse=tmp_path / "src")  # fmt: skip
    assert not (tmp_path / "out5").exists()
    for folder in ("out", "out2", "out3", "out4"):
        assert not (tmp_path / folder).exists(), folder
    # nothing of the source was touched
    assert validate_dataset(tmp_path / "src") == []


def test_the_cli_reuses_and_a_repair_keeps_the_budget(ray_session: str, tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    base = GenerateConfig(samples=4, seed=2, shard_size=2, progress=False)
    base = replace(base, mlflow=MlflowConfig(tracking_uri=uri))
    generate_cli.run(
        replace(base, out=str(tmp_path / "a"), max_iterations=5), sampler=standin_sampler()
    )
    bigger = replace(base, out=str(tmp_path / "b"), max_iterations=7, reuse=str(tmp_path / "a"))
    summary = generate_cli.run(bigger, sampler=standin_sampler())
    manifest = read_manifest(tmp_path / "b" / "zero_step")
    assert manifest["generate_config"]["max_iterations"] == 7
    rows = manifest["reuse"]["rows"]
    assert sum(rows[k] for k in ("copied", "checked", "earlier", "relabelled")) == 4
    client = mlflow.MlflowClient(uri)
    experiment = client.get_experiment_by_name("capgen")
    assert experiment is not None
    (run,) = client.search_runs(
        [experiment.experiment_id], order_by=["start_time DESC"], max_results=1
    )
    assert run.data.params["max_iterations"] == "7" and run.data.params["reuse"] != "null"
    # a repair rebuilds the settings from the manifest, budget included (same config hash)
    settings = validate_cli.settings_from_manifest(manifest)
    assert settings.capture.optimizer.max_iterations == 7
    digest = config_hash(settings, standin_sampler(), featuriser_of())
    assert digest == summary.motions[0].config_hash
    # an older manifest without the budget fields is read with the defaults
    old = dict(manifest, generate_config=dict(manifest["generate_config"]))
    for name in ("max_iterations", "torque_slack", "consensus_slack", "reuse"):
        old["generate_config"].pop(name)
    legacy = validate_cli.settings_from_manifest(old).capture.optimizer
    assert (legacy.max_iterations, legacy.torque_slack, legacy.consensus_slack) == (5, 1.1, 2.0)
    with pytest.raises(ValueError, match=r"max_iterations: 2 is not a number >= 3"):
        generate_cli.run(replace(base, out=str(tmp_path / "c"), max_iterations=2))
    with pytest.raises(ValueError, match=r"torque_slack: 0\.5 is not a number >= 1"):
        generate_cli.run(replace(base, out=str(tmp_path / "c"), torque_slack=0.5))
    assert not (tmp_path / "c").exists()
    # a bad source is refused before any folder, store or run exists
    refused = replace(base, out=str(tmp_path / "d"), reuse=str(tmp_path / "nothing"))
    refused = replace(refused, mlflow=MlflowConfig(tracking_uri=f"sqlite:///{tmp_path / 'd.db'}"))
    with pytest.raises(GenerationError, match=r"reuse: .*no manifest"):
        generate_cli.run(refused, sampler=standin_sampler())
    assert not (tmp_path / "d").exists() and not (tmp_path / "d.db").exists()
    assert file_sha256(tmp_path / "a" / "zero_step" / MANIFEST_NAME)  # the source is intact
