"""``cap-validate``: check every shard of a dataset; ``repair=true`` regenerates the bad ones.

    cap-validate out=data/generated             # exit 1 and one line per bad file
    cap-validate out=data/generated repair=true # regenerate exactly those shards

Checks (:func:`capgen.shards.validate_dataset`): each shard opens, has the manifest's
columns, config hash and schema version, holds exactly its ``sample_id``s (so its row count
matches the manifest) and the manifest's SHA-256; no shard is missing or extra; no
``sample_id`` appears twice. A repair first checks every bad folder (named after its motion,
its manifest's config hashing as recorded with this code), then, holding the folders' locks,
deletes the bad shard files and reruns each folder's generation with its own manifest's
config, which keeps every valid shard (see :func:`capgen.generation.generate`).
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import hydra
import mlflow
import ray
from hydra.utils import get_original_cwd
from omegaconf import DictConfig, OmegaConf

from capgen.generation import (
    Featuriser,
    GenerationError,
    GenerationSettings,
    GenerationSummary,
    Sampler,
    config_hash,
    default_featuriser,
    default_sampler,
    folder_locks,
    generate,
)
from capgen.shards import (
    MANIFEST_NAME,
    Problem,
    ShardError,
    motion_dirs,
    read_manifest,
    validate_dataset,
)
from captrain.focus import MANIFEST_KEY as FOCUS_MANIFEST_KEY
from captrain.focus import FocusError, sampler_from_manifest
from workflows.config import CONF_DIR, GenerateConfig, ValidateConfig
from workflows.generate import (
    absolute_tracking_uri,
    connect_ray,
    default_tracking_uri,
    ensure_experiment,
    flat_params,
    generation_settings,
    log_generation_summary,
)

#: ``max_iterations``, ``torque_slack``, ``consensus_slack`` of every dataset whose manifest
#: does not record them (written before the budget was a cap-generate setting: labeler v7).
BUDGET_BEFORE_SETTING = (5, 1.1, 2.0)


def settings_from_manifest(manifest: Mapping[str, Any]) -> GenerationSettings:
    """The generation settings a manifest was written with (from its ``generate_config``)."""
    plain = manifest.get("generate_config")
    if not isinstance(plain, Mapping):
        raise GenerationError(
            f"manifest of '{manifest.get('motion')}' has no generate_config: it was not "
            "written by cap-generate, so it cannot be repaired"
        )
    cfg = GenerateConfig(
        motion=str(manifest["motion"]),
        samples=int(plain["samples"]),
        seed=int(plain["seed"]),
        shard_size=int(plain["shard_size"]),
        robot=dict(plain["robot"]),
        qp_backend=str(plain["qp_backend"]),
        dt=float(plain["dt"]),
        max_iterations=int(plain.get("max_iterations", BUDGET_BEFORE_SETTING[0])),
        torque_slack=float(plain.get("torque_slack", BUDGET_BEFORE_SETTING[1])),
        consensus_slack=float(plain.get("consensus_slack", BUDGET_BEFORE_SETTING[2])),
    )
    return generation_settings(cfg)[0]


def _tracked_repair(
    cfg: ValidateConfig,
    problems: list[Problem],
    sampler: Sampler | None,
    featuriser: Featuriser | None,
) -> GenerationSummary:
    """:func:`repair` (the caller holds the locks) as an MLflow run of experiment ``capgen``:
    the problems found, then what a generation logs (counts, manifests, dataset lineage)."""
    uri = cfg.mlflow.tracking_uri or default_tracking_uri(Path.cwd())
    experiment_id = ensure_experiment(uri, cfg.mlflow.experiment)
    mlflow.set_tracking_uri(uri)
    started = connect_ray(cfg.ray)
    run_name = cfg.mlflow.run_name or f"repair-{Path(cfg.out).name}"
    try:
        with mlflow.start_run(experiment_id=experiment_id, run_name=run_name):
            mlflow.log_params({"out": cfg.out, "problems": len(problems)})
            mlflow.log_params(repair_params(problems))
            mlflow.set_tag("capgen.repair", "true")
            mlflow.log_text("\n".join(str(p) for p in problems) + "\n", "problems.txt")
            summary = repair(
                problems, sampler=sampler, featuriser=featuriser, progress=cfg.progress, lock=False
            )
            log_generation_summary(summary)
    finally:
        if started:
            ray.shutdown()
    return summary


def repair_params(problems: list[Problem]) -> dict[str, Any]:
    """The generation config of each motion folder a repair touches, flattened as a
    generation run logs it (:func:`workflows.generate.flat_params`, ``out`` left out), from
    its manifest's ``generate_config``: the keys as they are when every folder has the same
    config (one ``motion=all`` run), else prefixed ``<motion>.``. A folder whose manifest is
    unreadable or has no config adds nothing (the repair itself says why)."""
    configs: dict[str, dict[str, Any]] = {}
    for folder in sorted({p.file.parent for p in problems}):
        try:
            plain = read_manifest(folder).get("generate_config")
        except ShardError:
            continue
        if isinstance(plain, Mapping):
            configs[folder.name] = {k: v for k, v in flat_params(plain).items() if k != "out"}
    distinct = {json.dumps(c, sort_keys=True, default=str) for c in configs.values()}
    if len(distinct) == 1:
        return next(iter(configs.values()))
    return {f"{motion}.{k}": v for motion, config in configs.items() for k, v in config.items()}


def _repair_locks(out: Path) -> contextlib.AbstractContextManager[None]:
    """The locks of every motion folder of ``out`` (a dataset folder or one motion folder)."""
    folders = motion_dirs(out) if out.is_dir() else []
    if not folders:
        return contextlib.nullcontext()
    return folder_locks(folders[0].parent, [f.name for f in folders])


def repair(
    problems: list[Problem],
    *,
    sampler: Sampler | None = None,
    featuriser: Featuriser | None = None,
    progress: bool = True,
    lock: bool = True,
) -> GenerationSummary:
    """Regenerate exactly the shards named by ``problems`` (Ray must be initialised).

    Each motion folder is regenerated with its own manifest's config, under the folders'
    locks (:func:`capgen.generation.folder_locks`: refused while a generation writes them;
    ``lock=False`` when the caller holds them).

    Raises:
        GenerationError: a manifest is unreadable or of another motion than its folder, the
            config it records no longer hashes to its config hash (the code's labeler
            settings changed: generate anew instead; nothing is deleted), or a generation is
            writing the folder.
    """
    by_folder: dict[Path, list[Path]] = {}
    for problem in problems:
        folder, name = problem.file.parent, problem.file.name
        if name == MANIFEST_NAME:
            try:
                read_manifest(folder)
            except ShardError as e:
                raise GenerationError(f"cannot repair {problem}") from e
            by_folder.setdefault(folder, [])
        elif name.startswith("part-") and name.endswith(".parquet"):
            by_folder.setdefault(folder, []).append(problem.file)
        else:
            raise GenerationError(f"cannot repair {problem}")
    folders = sorted(by_folder)
    roots = {folder.parent for folder in folders}
    if len(roots) != 1:
        raise GenerationError(f"repair: bad shards under several dataset folders {sorted(roots)}")
    root = roots.pop()
    sampler = sampler or default_sampler()
    featuriser = featuriser or default_featuriser()
    # Every folder is checked before any file is deleted: its name is its motion and its
    # manifest's config still hashes as recorded (else the repair would relabel nothing
    # and the valid shards of a sha mismatch would be gone).
    plans = []
    for folder in folders:
        manifest = read_manifest(folder)
        if folder.name != manifest.get("motion"):
            raise GenerationError(
                f"cannot repair {folder}: its manifest is of motion '{manifest.get('motion')}'; "
                "a motion folder must be named after its motion"
            )
        settings = settings_from_manifest(manifest)
        # a focused dataset is resampled by the model copy beside its shards
        try:
            folder_sampler = sampler_from_manifest(folder, manifest, sampler, featuriser)
        except FocusError as e:
            raise GenerationError(f"cannot repair {folder}: {e}") from e
        digest = config_hash(settings, folder_sampler, featuriser)
        if digest != manifest.get("config_hash"):
            raise GenerationError(
                f"cannot repair {folder}: its config hashes to {digest} with this code, the "
                f"manifest records {manifest.get('config_hash')} (the labeler's settings or "
                "code changed); generate the dataset anew into another out"
            )
        # what cap-generate wrote beside
        keys = ("generate_config", "generate_motions", FOCUS_MANIFEST_KEY)
        extra: dict[str, Any] = {k: manifest[k] for k in keys if k in manifest}
        plans.append((folder, settings, extra, folder_sampler))
    summaries = []
    with folder_locks(root, [f.name for f in folders]) if lock else contextlib.nullcontext():
        for folder, settings, extra, folder_sampler in plans:  # each with its own config
            for path in by_folder[folder]:
                path.unlink(missing_ok=True)
            summaries.append(
                generate(
                    [settings],
                    root,
                    sampler=folder_sampler,
                    featuriser=featuriser,
                    progress=progress,
                    manifest_extra=extra,
                    lock=False,
                )
            )
    return GenerationSummary(
        tuple(m for s in summaries for m in s.motions),
        summaries[-1].code_version,
        sum(s.seconds for s in summaries),
        sum(s.computed_samples for s in summaries),
    )


def run(
    cfg: ValidateConfig,
    *,
    sampler: Sampler | None = None,
    featuriser: Featuriser | None = None,
    stream: IO[str] | None = None,
) -> list[Problem]:
    """Validate ``cfg.out`` (and repair it when asked); returns the problems left.

    A repair holds the motion folders' locks from the first validation on, so that a
    generation finishing meanwhile cannot turn what was found into the wrong repair.
    """
    log = stream or sys.stdout
    out = Path(cfg.out)
    with _repair_locks(out) if cfg.repair else contextlib.nullcontext():
        problems = validate_dataset(out)
        for problem in problems:
            print(f"BAD {problem}", file=log)
        repairable = [p for p in problems if p.repairable]
        if repairable and cfg.repair:
            # what a repair cannot regenerate (a motion folder without a manifest) is left
            # for the command its reason names, and reported below as still bad
            summary = _tracked_repair(cfg, repairable, sampler, featuriser)
            redone = sum(len(m.computed) for m in summary.motions)
            print(f"repaired: regenerated {redone} shards", file=log)
            problems = validate_dataset(out)
            for problem in problems:
                print(f"STILL BAD {problem}", file=log)
    if not problems:
        n = len(motion_dirs(out))
        print(f"OK {out}: {n} motion folder{'s' if n != 1 else ''}, every shard valid", file=log)
    for folder in motion_dirs(out) if out.is_dir() else []:
        # not an error (labels may agree), but a dataset resumed by other code says so
        try:
            versions = read_manifest(folder).get("code_versions", [])
        except ShardError:
            continue  # reported above
        if len(versions) > 1:
            print(f"NOTE {folder}: shards labelled by code versions {versions}", file=log)
    return problems


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="validate")
def main(dict_cfg: DictConfig) -> None:
    """Hydra entry point; exits with status 1 when the dataset has problems left."""
    cfg = OmegaConf.to_object(dict_cfg)
    assert isinstance(cfg, ValidateConfig)
    cwd = Path(get_original_cwd())
    cfg.out = str((cwd / cfg.out).resolve())
    cfg.mlflow.tracking_uri = absolute_tracking_uri(cfg.mlflow.tracking_uri, cwd)
    if run(cfg):
        sys.exit(1)


if __name__ == "__main__":
    main()


__all__ = ["main", "repair", "run", "settings_from_manifest"]
