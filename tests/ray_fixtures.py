"""Shared fixtures of the generation tests: one local Ray, a real ``mlflow server``, and a
stand-in sampler.

Import the fixtures into a test module with ``from ray_fixtures import ...`` (pytest then
finds them by name). The stand-in sampler makes the generation tests fast (the real
:mod:`capgen.sampling` and labeler run in ``test_default_sampler_all_motions``): it builds
valid zero-step Talos problems (left sole at ``[0, 0.085, 0, 0, 0, 0]``, CoM above it,
horizontal pushes up to ``m * 0.6`` kg m/s, ~30 ms a label, a mix of labels). It is pickled by
value, so Ray workers never need to import this file.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import ray
import ray.cloudpickle

from capgen.capture.problem import CaptureMotion, CaptureProblem
from capgen.generation import Sampler
from capgen.robot import RobotModel

ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])

STANDIN_FOOT = (0.0, 0.085, 0.0, 0.0, 0.0, 0.0)
STANDIN_COM = (0.0, 0.085, 0.86)


@dataclass(frozen=True)
class StandInSampleProblems:
    """Stand-in for ``capgen.sampling.sample_problems`` (zero-step problems only).

    Attributes:
        delay_s: Sleep per call, to make a shard last long enough to interrupt [s].
        crash_marker: If this file exists when a shard starts labelling, the first process
            to delete it exits at once (``os._exit(1)``): a worker dying mid-shard, once.
    """

    delay_s: float = 0.0
    crash_marker: str | None = None

    def __call__(
        self, robot: RobotModel, motion: str, n: int, rng: np.random.Generator
    ) -> list[CaptureProblem]:
        if CaptureMotion(motion) is not CaptureMotion.ZERO_STEP:
            raise ValueError(f"the stand-in sampler only makes zero-step problems, not {motion}")
        angles = rng.uniform(0.0, 2.0 * np.pi, n)
        magnitudes = rng.uniform(0.0, 0.6 * robot.mass, n)
        problems = [
            CaptureProblem(
                CaptureMotion.ZERO_STEP,
                "left",
                STANDIN_FOOT,
                STANDIN_COM,
                (m * np.cos(a), m * np.sin(a), 0.0),
            )
            for a, m in zip(angles, magnitudes, strict=True)
        ]
        if self.delay_s:
            time.sleep(self.delay_s)
        if self.crash_marker is not None:
            try:
                os.unlink(self.crash_marker)
            except FileNotFoundError:
                pass
            else:
                os._exit(1)
        return problems


def standin_shard_seeds(seed: int, n_shards: int) -> Sequence[np.random.SeedSequence]:
    """Stand-in for ``capgen.sampling.shard_seeds``."""
    return np.random.SeedSequence(seed).spawn(n_shards)


def standin_sampler(delay_s: float = 0.0, crash_marker: Path | None = None) -> Sampler:
    """The stand-in :class:`~capgen.generation.Sampler` (see the module docstring)."""
    return Sampler(
        StandInSampleProblems(delay_s, None if crash_marker is None else str(crash_marker)),
        standin_shard_seeds,
        "tests.standin_zero_step",
    )


@pytest.fixture(scope="session")
def ray_session() -> Iterator[str]:
    """One local Ray (2 CPUs) for the whole suite; yields its address for other drivers."""
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    if started:
        ray.shutdown()


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="session")
def mlflow_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real ``mlflow server`` on 127.0.0.1 (temporary SQLite store and artifact root);
    yields its URI."""
    root = tmp_path_factory.mktemp("mlflow_server")
    port = free_port()
    log = (root / "server.log").open("w")
    mlflow_cli = Path(sys.executable).with_name("mlflow")
    process = subprocess.Popen(
        [
            str(mlflow_cli),
            "server",
            "--backend-store-uri",
            f"sqlite:///{root / 'mlflow.db'}",
            "--artifacts-destination",
            str(root / "artifacts"),
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    uri = f"http://127.0.0.1:{port}"
    try:
        _wait_for_health(uri, process, root / "server.log")
        yield uri
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        log.close()


def _wait_for_health(uri: str, process: subprocess.Popen[bytes], log: Path) -> None:
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"mlflow server exited ({process.returncode}):\n{log.read_text()}")
        try:
            with urllib.request.urlopen(f"{uri}/health", timeout=1.0) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.25)
    raise RuntimeError(f"mlflow server at {uri} not healthy after 60 s:\n{log.read_text()}")
