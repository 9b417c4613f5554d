"""The operations scripts under ``scripts/``: run for real on a temporary folder."""

from __future__ import annotations

import os
import shutil
import signal
import sqlite3
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def _tracked(root: Path) -> set[str]:
    out = subprocess.run(
        ["git", "-C", str(root), "ls-files"], check=True, capture_output=True, text=True
    )
    return set(out.stdout.split())


def _commits(root: Path) -> int:
    out = subprocess.run(
        ["git", "-C", str(root), "rev-list", "--count", "HEAD"], capture_output=True, text=True
    )
    return int(out.stdout) if out.returncode == 0 else 0


def _wait_for(predicate: Callable[[], bool], timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


@contextmanager
def _snapshotting(root: Path, interval_s: int = 1) -> Iterator[None]:
    """``snapshot_data.sh root interval_s`` running in its own process group while inside;
    the whole group (bash, and any git or sleep it started) is killed after."""
    process = subprocess.Popen(
        ["bash", str(SCRIPTS / "snapshot_data.sh"), str(root), str(interval_s)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        yield
    finally:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)


def _git(root: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True)


def test_snapshot_commits_finished_shards_and_skips_temporary_files(tmp_path: Path) -> None:
    """A finished shard and its manifest are committed; a shard still being written
    (``.tmp-*``, the name ``capgen.shards`` writes to), the frozen clone (a repository of its
    own) and the live MLflow store are not, but a consistent copy of the store is; a shard
    finished later lands in a later snapshot."""
    motion = tmp_path / "test" / "zero_step"
    motion.mkdir(parents=True)
    (motion / "part-00000.parquet").write_bytes(b"finished shard")
    (motion / "_manifest.json").write_text("{}")
    (motion / ".tmp-part-00001-abc.parquet").write_bytes(b"half a shard")
    clone = tmp_path / "code"
    clone.mkdir()
    _git(clone, "init", "--quiet")
    (clone / "README.md").write_text("frozen clone")
    with sqlite3.connect(tmp_path / "mlflow.db") as store:
        store.execute("create table runs (name text)")
        store.execute("insert into runs values ('generate-zero_step')")
    with _snapshotting(tmp_path):
        assert _wait_for(lambda: _commits(tmp_path) >= 1), "no snapshot within 30 s"
        tracked = _tracked(tmp_path)
        assert "test/zero_step/part-00000.parquet" in tracked
        assert "test/zero_step/_manifest.json" in tracked
        assert not any(".tmp" in name for name in tracked)
        assert not any(name == "code" or name.startswith("code/") for name in tracked)
        assert "mlflow.db" not in tracked
        assert "mlflow-snapshot.db" in tracked
        with sqlite3.connect(tmp_path / "mlflow-snapshot.db") as copy:
            assert copy.execute("select name from runs").fetchall() == [("generate-zero_step",)]
        (motion / "part-00001.parquet").write_bytes(b"finished later")
        assert _wait_for(lambda: "test/zero_step/part-00001.parquet" in _tracked(tmp_path))


def test_snapshot_commits_in_a_repository_without_a_git_identity(tmp_path: Path) -> None:
    """A data folder that is already a repository, with no user name or e-mail configured
    and a ``.gitignore`` of its own, still gets snapshots, and its ignore rules are extended
    rather than trusted."""
    _git(tmp_path, "init", "--quiet")
    (tmp_path / ".gitignore").write_text("*.log\n")
    (tmp_path / "part-00000.parquet").write_bytes(b"finished shard")
    (tmp_path / ".tmp-part-00001-abc.parquet").write_bytes(b"half a shard")
    (tmp_path / "run.log").write_text("progress")
    with _snapshotting(tmp_path):
        assert _wait_for(lambda: _commits(tmp_path) >= 1), "no snapshot within 30 s"
    tracked = _tracked(tmp_path)
    assert "part-00000.parquet" in tracked
    assert not any(".tmp" in name for name in tracked)
    assert "run.log" not in tracked


def test_snapshot_refuses_bad_arguments(tmp_path: Path) -> None:
    """No folder, a missing folder or a bad interval: exit status 2, a message naming the
    argument, and nothing created."""

    def snapshot(*args: str) -> subprocess.CompletedProcess[str]:
        command = ["bash", str(SCRIPTS / "snapshot_data.sh"), *args]
        return subprocess.run(command, capture_output=True, text=True, timeout=10)

    result = snapshot()
    assert result.returncode == 2
    assert "usage" in result.stderr
    missing = tmp_path / "missing"
    result = snapshot(str(missing), "1")
    assert result.returncode == 2
    assert "DATA_ROOT" in result.stderr
    assert not missing.exists()
    result = snapshot(str(tmp_path), "soon")
    assert result.returncode == 2
    assert "INTERVAL_S" in result.stderr
    assert not (tmp_path / ".git").exists()


@pytest.mark.parametrize("priority", ["low", "20", "-1", "1.5"])
def test_paper_dataset_refuses_a_bad_priority(tmp_path: Path, priority: str) -> None:
    """A ``PRIORITY`` that is not an integer 0-19: exit status 2 and a message naming
    ``PRIORITY``, before the data folder or its clone is created."""
    root = tmp_path / "data"
    result = subprocess.run(
        ["bash", str(SCRIPTS / "paper_dataset.sh"), str(root)],
        capture_output=True,
        text=True,
        timeout=10,
        env={**os.environ, "PRIORITY": priority},
    )
    assert result.returncode == 2
    assert "PRIORITY" in result.stderr
    assert not root.exists()


_AUTOGROUPS = Path("/proc/self/autogroup").is_file()


def _autogroup(pid: int) -> str:
    return Path(f"/proc/{pid}/autogroup").read_text().strip()


def _pids_named(name: str) -> list[int]:
    out = subprocess.run(["pgrep", "-f", f"^{name}"], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


@pytest.mark.skipif(
    not _AUTOGROUPS or shutil.which("pgrep") is None, reason="needs autogroups and pgrep"
)
def test_lowered_lowers_its_own_session_once_the_marker_runs(tmp_path: Path) -> None:
    """The command runs in a new autogroup, left at the normal share until a process named
    like the pattern runs, then lowered to the priority (nice 7 here); the caller's group is
    untouched and the command's exit status is the script's."""
    marker = f"capture-marker-{os.getpid()}"
    script = f"sleep 2; exec -a {marker} sleep 3; "
    ours = _autogroup(os.getpid())
    lowered = subprocess.Popen(
        ["bash", str(SCRIPTS / "lowered.sh"), "7", marker, "--", "bash", "-c", script],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert _wait_for(lambda: bool(_pids_named(marker)), timeout_s=10)
        (job,) = _pids_named(marker)
        assert _autogroup(job) != _autogroup(os.getpid())
        assert _wait_for(lambda: _autogroup(job).endswith("nice 7"), timeout_s=5)
        assert os.getpriority(os.PRIO_PROCESS, job) >= 7
        assert _autogroup(os.getpid()) == ours
        _, err = lowered.communicate(timeout=20)
    finally:
        lowered.kill()
    assert lowered.returncode == 0
    assert "lowered to 7" in err
    result = subprocess.run(
        ["bash", str(SCRIPTS / "lowered.sh"), "7", marker, "--", "bash", "-c", "exit 3"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert result.returncode == 3
    assert "lowered" not in result.stderr


@pytest.mark.skipif(shutil.which("pkill") is None, reason="needs pkill")
def test_lowered_passes_a_stop_on_to_every_process_of_the_job(tmp_path: Path) -> None:
    """TERM to the script stops the whole job, a child in a process group of its own (as
    Ray's workers are) included."""
    marker = f"capture-child-{os.getpid()}"
    script = f"set -m; exec -a {marker} sleep 60 & sleep 61; wait"
    lowered = subprocess.Popen(
        ["bash", str(SCRIPTS / "lowered.sh"), "19", marker, "--", "bash", "-c", script],
        stderr=subprocess.DEVNULL,
    )
    try:
        assert _wait_for(lambda: bool(_pids_named(marker)), timeout_s=10)
        (child,) = _pids_named(marker)
        assert os.getpgid(child) == child
        lowered.send_signal(signal.SIGTERM)
        lowered.wait(timeout=10)
        assert _wait_for(lambda: not _pids_named(marker), timeout_s=10)
    finally:
        lowered.kill()
        for pid in _pids_named(marker):
            os.kill(pid, signal.SIGKILL)


def _counting_command(tmp_path: Path, statuses: list[int]) -> list[str]:
    """A command that appends a line to ``tries`` and exits with ``statuses[n]`` on its
    n-th run (the last status once they run out)."""
    tries = tmp_path / "tries"
    script = (
        f'n=0; [[ -f "{tries}" ]] && n=$(wc -l < "{tries}"); echo x >> "{tries}"; '
        f"s=({' '.join(map(str, statuses))}); "
        'i=$(( n < ${#s[@]} ? n : ${#s[@]} - 1 )); exit "${s[$i]}"'
    )
    return ["bash", "-c", script]


def _tries(tmp_path: Path) -> int:
    return len((tmp_path / "tries").read_text().splitlines())


@pytest.mark.parametrize(
    ("statuses", "tries", "runs", "status"),
    [
        ([75, 75, 0], 3, 3, 0),  # two temporary failures, then done
        ([75], 3, 3, 75),  # always failing: stops after TRIES with the status
        ([75, 1], 3, 2, 1),  # another failure ends at once
        ([0], 3, 1, 0),
        ([143], 3, 1, 143),  # a stopped command is not run again
    ],
)
def test_retry_runs_again_only_on_the_given_status(
    tmp_path: Path, statuses: list[int], tries: int, runs: int, status: int
) -> None:
    retry = ["bash", str(SCRIPTS / "retry.sh"), str(tries), "0", "75", "--"]
    result = subprocess.run(
        [*retry, *_counting_command(tmp_path, statuses)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert (result.returncode, _tries(tmp_path)) == (status, runs)
    assert result.stderr.count("retry.sh: exit 75") == runs - 1  # each run again is said


@pytest.mark.parametrize(
    ("script", "args", "named"),
    [
        ("lowered.sh", ["7", "marker"], "usage"),
        ("lowered.sh", ["7", "marker", "true"], "usage"),
        ("lowered.sh", ["high", "marker", "--", "true"], "PRIORITY"),
        ("lowered.sh", ["20", "marker", "--", "true"], "PRIORITY"),
        ("lowered.sh", ["7", "", "--", "true"], "PATTERN"),
        ("retry.sh", ["3", "0", "75", "true"], "usage"),
        ("retry.sh", ["x", "0", "75", "--", "true"], "TRIES"),
        ("retry.sh", ["0", "0", "75", "--", "true"], "TRIES"),
        ("retry.sh", ["3", "-1", "75", "--", "true"], "PAUSE"),
        ("retry.sh", ["3", "0", "0", "--", "true"], "STATUS"),
        ("retry.sh", ["3", "0", "256", "--", "true"], "STATUS"),
    ],
)
def test_job_wrappers_refuse_bad_arguments(
    script: str, args: list[str], named: str, tmp_path: Path
) -> None:
    """``lowered.sh`` and ``retry.sh``: a missing ``--``, a priority outside 0-19, an empty
    pattern, tries below 1, a negative pause or a status outside 1-255 is exit status 2, a
    message naming the argument, and the command never run."""
    flag = tmp_path / "ran"
    if args[-1] == "true":
        args = [*args[:-1], "touch", str(flag)]
    result = subprocess.run(
        ["bash", str(SCRIPTS / script), *args], capture_output=True, text=True, timeout=10
    )
    assert result.returncode == 2
    assert named in result.stderr
    assert not flag.exists()
