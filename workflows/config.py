"""Hydra schemas of the entry points: dataclasses in a ConfigStore, values in ``conf/*.yaml``.

``conf/label.yaml`` and ``conf/demo.yaml`` name these schemas first in their defaults list, so
Hydra checks every key and type against them at start: ``cap-label problem=...`` (a typo) or
``dt=fast`` fails with Hydra's own message before any work is done.

``robot`` is a Hydra config group (``conf/robot/<name>.yaml``), because Hydra treats
``robot=g1`` on the command line as a group choice as soon as that folder exists next to the
app configs. Through Hydra the field therefore holds the selected robot config as a mapping;
from Python it may also be a robot name or a path to a robot YAML file (see
:func:`capgen.robot.load_robot_config`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from capgen.kinodynamics.optimizer import KinoDynamicSettings
from capgen.robot import RobotConfig, load_robot_config, robot_config_from_dict

#: The repository's ``conf`` folder, as an absolute path: Hydra reads a relative
#: ``config_path`` as a Python package (``conf``) when the app runs as ``python -m`` or as a
#: console script, and ``conf`` is a plain folder.
CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")


@dataclass
class LabelConfig:
    """Configuration of ``cap-label``.

    Attributes:
        problems: Input JSONL file, one capture problem per line.
        out: Output JSONL file, one label per input line, same order (written atomically).
        robot: Robot config: a mapping (Hydra group ``robot``), a name or a YAML path.
        plot: Save one PNG per problem.
        plot_dir: Folder of the PNGs; default ``<out folder>/<out stem>_plots``.
        qp_backend: QP solver of the centroidal problems, ``piqp`` or ``proxsuite``.
        dt: Knot spacing of the optimiser [s].
    """

    problems: str = MISSING
    out: str = MISSING
    robot: Any = "talos"
    plot: bool = False
    plot_dir: str | None = None
    qp_backend: str = "piqp"
    dt: float = 0.1  # [s]


@dataclass
class DemoConfig:
    """Configuration of ``python -m workflows.demo``.

    Attributes:
        out_dir: Folder of the demo's plot, data (``data/{train,test}``) and MLflow store
            (``mlflow.db``).
        robot: Robot config: a mapping (Hydra group ``robot``), a name or a YAML path.
        pipeline: After labelling the built-in problems, run the pipeline in miniature:
            generate zero-step data on Ray, train and register a classifier, predict.
        train_samples: Zero-step training samples the pipeline generates [-].
        test_samples: Separately seeded zero-step test samples [-].
        seed: Seed of the training data (the test data uses ``seed + 1000``) [-].
        num_cpus: CPUs of the in-process Ray (``null``: all of this machine's) [-].
    """

    out_dir: str = "demo_output"
    robot: Any = "talos"
    pipeline: bool = True
    train_samples: int = 600
    test_samples: int = 300
    seed: int = 0
    num_cpus: int | None = None


def robot_config_of(robot: Any) -> RobotConfig:
    """The :class:`RobotConfig` a ``robot`` field stands for (mapping, name or YAML path)."""
    if isinstance(robot, dict):
        return robot_config_from_dict(robot)
    if isinstance(robot, str):
        return load_robot_config(robot)
    raise TypeError(f"robot: expected a robot config mapping, name or path, got {robot!r}")


def register_configs() -> None:
    """Register the schemas as ``label_schema`` and ``demo_schema`` (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="label_schema", node=LabelConfig)
    cs.store(name="demo_schema", node=DemoConfig)


register_configs()

__all__ = ["CONF_DIR", "DemoConfig", "LabelConfig", "register_configs", "robot_config_of"]


# --- Generation (cap-generate, cap-validate) -------------------------------------------------


@dataclass
class RayConfig:
    """Where the Ray tasks run.

    Attributes:
        address: ``null`` starts Ray in this process with ``num_cpus``; ``auto`` joins the
            cluster of this node; ``ray://host:10001`` goes through Ray Client.
        num_cpus: CPUs of an in-process Ray (``null``: all of this machine's).
    """

    address: str | None = None
    num_cpus: int | None = None


@dataclass
class FocusConfig:
    """Boundary-focused sampling (:mod:`captrain.focus`): keep, of every ``candidates``
    problems drawn, one the model is unsure of; off while ``model`` is ``null``.

    Attributes:
        model: Classifier of the motion generated: a registry URI
            (``models:/capturability-one_step_foot@champion``) or a model folder (a shipped
            ``models/<motion>``, or a dataset's ``<out>/<motion>/_focus_model`` copy);
            ``null``: uniform sampling.
        candidates: Problems drawn per sample kept (>= 2) [-].
        rule: ``weighted`` (drawn with weights ``p (1 - p)``) or ``nearest`` (``p`` nearest
            0.5).
        tracking_uri: Registry of a ``models:/`` URI; ``null``: ``mlflow.tracking_uri``.
    """

    model: str | None = None
    candidates: int = 4
    rule: str = "weighted"
    tracking_uri: str | None = None


@dataclass
class MlflowConfig:
    """Where the generation run is tracked.

    Attributes:
        tracking_uri: MLflow tracking URI; ``null``: ``sqlite:///<cwd>/mlruns/mlflow.db``
            (absolute), artifacts beside it in ``mlruns/artifacts``.
        experiment: Experiment name.
        run_name: Run name (``null``: ``generate-<motion>-<seed>``).
    """

    tracking_uri: str | None = None
    experiment: str = "capgen"
    run_name: str | None = None


@dataclass
class GenerateConfig:
    """Configuration of ``cap-generate``.

    Attributes:
        motion: Capture motion (``zero_step``, ``one_step_foot``, ``one_step_palm_same``,
            ``one_step_palm_opposite``) or ``all`` for the four.
        samples: Samples per motion [-].
        seed: Root seed [-].
        shard_size: Samples per shard, one Ray task each [-].
        out: Dataset folder; shards go to ``<out>/<motion>/``.
        robot: Robot config: a mapping (Hydra group ``robot``), a name or a YAML path.
        qp_backend: QP solver of the centroidal problems, ``piqp`` or ``proxsuite``.
        dt: Knot spacing of the optimiser [s].
        max_iterations: The optimiser's iteration budget: dynamics/kinematics iterations
            at most (``KinoDynamicSettings``, as the next two) [-].
        torque_slack: Iterate on while the largest joint torque is over its limit by at
            most this factor [-].
        consensus_slack: Iterate on while every consensus error is within this many
            times its tolerance [-].
        reuse: A dataset folder labelled with the same settings but a budget at most this
            one: its labels that this budget reproduces are copied, the others labelled
            again (:mod:`capgen.reuse`); ``null``: label every sample.
        max_in_flight: Ray tasks in flight at most (``null``: twice the cluster's CPUs).
        progress: Show the progress bar.
        focus: Boundary-focused sampling (off by default); a focused dataset is for extra
            training rows only (``cap-train extra_data=[...]``).
        ray: Ray settings.
        mlflow: MLflow settings.
    """

    motion: str = "zero_step"
    samples: int = 1000
    seed: int = 0
    shard_size: int = 200
    out: str = "data/generated"
    robot: Any = "talos"
    qp_backend: str = "piqp"
    dt: float = 0.1  # [s]
    max_iterations: int = KinoDynamicSettings.max_iterations
    torque_slack: float = KinoDynamicSettings.torque_slack
    consensus_slack: float = KinoDynamicSettings.consensus_slack
    reuse: str | None = None
    max_in_flight: int | None = None
    progress: bool = True
    focus: FocusConfig = field(default_factory=FocusConfig)
    ray: RayConfig = field(default_factory=RayConfig)
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)


@dataclass
class ValidateConfig:
    """Configuration of ``cap-validate``.

    Attributes:
        out: Dataset folder (``<out>/<motion>/_manifest.json``) or one motion folder.
        repair: Regenerate exactly the bad shards (config from the manifests).
        progress: Show the progress bar while repairing.
        ray: Ray settings of a repair.
        mlflow: Where a repair is tracked (a run ``repair-<folder>`` in experiment
            ``capgen``, as a generation is).
    """

    out: str = MISSING
    repair: bool = False
    progress: bool = True
    ray: RayConfig = field(default_factory=RayConfig)
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)


def register_generation_configs() -> None:
    """Register ``generate_schema`` and ``validate_schema`` (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="generate_schema", node=GenerateConfig)
    cs.store(name="validate_schema", node=ValidateConfig)


register_generation_configs()

__all__ += [
    "GenerateConfig",
    "MlflowConfig",
    "RayConfig",
    "ValidateConfig",
    "register_generation_configs",
]


# --- Training (cap-train, cap-ship, cap-register) --------------------------------------------


@dataclass
class SweepModelNames:
    """The network's settings under the names of the training issue's sweep example
    (``cap-train -m model.hidden_units=128,256 train.lr=5e-5,1e-4``); ``null`` keeps the flat
    field (``hidden``), a value replaces it.

    Attributes:
        hidden_units: Width of every hidden layer, their number kept (``hidden``) [-].
    """

    hidden_units: int | None = None


@dataclass
class SweepTrainNames:
    """The optimiser's settings under the sweep example's names (see :class:`SweepModelNames`).

    Attributes:
        lr: Adam step size (``learning_rate``) [-].
    """

    lr: float | None = None


@dataclass
class TrainConfig:
    """Configuration of ``cap-train``.

    Attributes:
        motion: Capture motion or ``all`` for the four (one MLflow child run each).
        data: Dataset folder (``<data>/<motion>/``), split into train/validation by
            ``sample_id`` hash.
        test_data: Separately seeded test dataset folder (``<test_data>/<motion>/``).
        extra_data: Dataset folders whose rows join the training split only, never the
            validation split or the test (e.g. boundary-focused ones, ``cap-generate
            focus.model=...``); of the same labeler settings, with other seeds than
            ``data`` and ``test_data``. With ``motion=all`` a folder may hold some motions.
        hidden: Units of each hidden ReLU layer [-].
        dropout: Dropout between layers [-].
        learning_rate: Adam step size [-].
        batch_size: Samples per step [-].
        max_epochs: Epochs at most per member [-].
        patience: Epochs without a better validation loss before stopping [-].
        val_fraction: Share of ``sample_id`` hashes in validation [-].
        train_fraction: Share of the dataset used at all, by a salted ``sample_id`` hash
            (nested subsets for learning curves; 1: all) [-].
        ensemble: Member networks K, their mean probability is used [-].
        calibrate: Temperature scaling on the validation split.
        threshold: Probability from which a problem is predicted captured [-].
        operating_specificity: Also log the test metrics at the threshold where the
            validation split's specificity reaches this (an operating point chosen without
            the test set, metrics ``operating_point.*``), e.g. 0.96; ``None``: none [-].
        seed: Root seed; member k uses ``seed + k`` [-].
        touchdown_targets: One-step motions also learn "captured with a touch-down at or
            before t" for the labeler's earlier touch-down times, as auxiliary outputs
            (:mod:`captrain.train`).
        reason_targets: Also learn the labeler's reason (captured or which check failed) as
            an auxiliary softmax output (:mod:`captrain.train`).
        lr_plateau_patience: ``P``: after more than ``P`` epochs without a better
            validation loss the learning rate is multiplied by ``lr_plateau_factor``, and a
            member stops after two such cuts in a row; 0: constant (the paper); at most
            ``patience - 2`` (:class:`captrain.train.TrainSettings`) [-].
        lr_plateau_factor: Factor of each learning-rate reduction, in (0, 1) [-].
        num_threads: ``torch.set_num_threads`` during the job (restored after) [-].
        register: Register the model as ``capturability-<motion>`` and apply the champion
            rule.
        accuracy_floor: Test accuracy a version needs to become champion [-].
        min_test_samples: Test samples a motion needs at least, unlabelled ones included (the
            issue's 5,000 give the accuracy to about half a point; set it lower for a small
            experiment) [-].
        allow_labeler_mismatch: Score on a test set labelled with other labeler or robot
            settings than the training data (the manifests' ``capture`` and ``robot``
            entries), e.g. to measure a model on a newer labeler's labels; refused by
            default, naming the first difference.
        allow_incomplete_data: Train on the finished shards of a training dataset (and of
            the ``extra_data`` folders) whose generation is still running or was stopped
            (each finished shard validated in full, the rest left out; the run logs
            ``dataset_shards_used`` of ``dataset_shards_planned`` and the tag
            ``dataset_complete``); refused by default. The test data must always be
            complete.
        model: ``model.hidden_units``, the sweep example's name for the layer width.
        train: ``train.lr``, the sweep example's name for ``learning_rate``.
        mlflow: MLflow settings (experiment ``captrain``).
    """

    motion: str = "zero_step"
    data: str = MISSING
    test_data: str = MISSING
    extra_data: list[str] = field(default_factory=list)
    hidden: list[int] = field(default_factory=lambda: [256, 256, 256])
    dropout: float = 0.1
    learning_rate: float = 5e-5
    batch_size: int = 256
    max_epochs: int = 200
    patience: int = 30
    val_fraction: float = 0.2
    train_fraction: float = 1.0
    ensemble: int = 1
    calibrate: bool = True
    threshold: float = 0.5
    operating_specificity: float | None = None
    seed: int = 0
    touchdown_targets: bool = True
    reason_targets: bool = True
    lr_plateau_patience: int = 0
    lr_plateau_factor: float = 0.2
    num_threads: int = 1
    register: bool = True
    accuracy_floor: float = 0.9
    min_test_samples: int = 5000
    allow_labeler_mismatch: bool = False
    allow_incomplete_data: bool = False
    model: SweepModelNames = field(default_factory=SweepModelNames)
    train: SweepTrainNames = field(default_factory=SweepTrainNames)
    mlflow: MlflowConfig = field(default_factory=lambda: MlflowConfig(experiment="captrain"))

    def resolved(self) -> TrainConfig:
        """This config with ``model.hidden_units`` and ``train.lr`` folded into ``hidden`` and
        ``learning_rate`` (what is trained); the group fields are kept, so that the runs of a
        sweep log the names it was written with. Idempotent."""
        hidden, lr = list(self.hidden), self.learning_rate
        if self.model.hidden_units is not None:
            if self.model.hidden_units < 1:
                raise ValueError(
                    f"model.hidden_units: {self.model.hidden_units} is not >= 1; e.g. "
                    "model.hidden_units=256"
                )
            hidden = [int(self.model.hidden_units)] * len(hidden)
        if self.train.lr is not None:
            if not (math.isfinite(self.train.lr) and self.train.lr > 0.0):
                raise ValueError(
                    f"train.lr: {self.train.lr} is not a positive number; e.g. train.lr=5e-5"
                )
            lr = float(self.train.lr)
        return replace(self, hidden=hidden, learning_rate=lr)


@dataclass
class ShipConfig:
    """Configuration of ``cap-ship``: copy registered models into the shipped folder.

    Attributes:
        motion: Capture motion or ``all`` for the four.
        version: Registered version to ship (``null``: the one ``alias`` points to); only
            with a single motion.
        alias: Alias shipped when ``version`` is ``null``.
        out: Folder of shipped models; a model goes to ``<out>/<motion>/`` (MLflow model
            folder plus ``metrics.json``, ``params.json``, ``config.yaml``,
            ``registered.json``; see :mod:`captrain.shipped`).
        tracking_uri: MLflow tracking and registry URI (``null``:
            ``sqlite:///<cwd>/mlruns/mlflow.db``).
    """

    motion: str = "zero_step"
    version: int | None = None
    alias: str = "champion"
    out: str = "models"
    tracking_uri: str | None = None


@dataclass
class RegisterConfig:
    """Configuration of ``cap-register``: register shipped model folders into a registry.

    Attributes:
        models: The folder of shipped models (every ``<models>/<motion>/``) or one model
            folder; ``cap-register models/`` is ``cap-register models=models/``.
        tracking_uri: MLflow tracking and registry URI (``null``:
            ``sqlite:///<cwd>/mlruns/mlflow.db``).
        experiment: Experiment of the registering runs (``register-shipped-<motion>``).
        accuracy_floor: Test accuracy a version needs to become champion [-].
    """

    models: str = "models"
    tracking_uri: str | None = None
    experiment: str = "captrain"
    accuracy_floor: float = 0.9


def register_training_configs() -> None:
    """Register ``train_schema``, ``ship_schema`` and ``register_schema`` (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="ship_schema", node=ShipConfig)
    cs.store(name="register_schema", node=RegisterConfig)


register_training_configs()

__all__ += ["RegisterConfig", "ShipConfig", "TrainConfig", "register_training_configs"]
