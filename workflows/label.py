"""``cap-label``: label capture problems from a JSONL file into a JSONL file.

    cap-label problems=problems.jsonl out=labels.jsonl [robot=g1] [plot=true]

Contract: one output line per input line, in the same order. A line that is blank, is not
JSON or is not a valid problem gets ``captured: null`` and a reason naming the line or the
field; the others go on. The output is written to a temporary file next to ``out`` and moved
over it only when every line is done, so an existing output survives a crash or Ctrl-C.
"""

from __future__ import annotations

import json
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

import hydra
from hydra.utils import get_original_cwd
from omegaconf import DictConfig, OmegaConf

from capgen.capture.labeler import CaptureLabeler, CaptureResult, CaptureSettings
from capgen.kinodynamics.optimizer import KinoDynamicSettings
from capgen.plotting import plot_capture
from capgen.robot import load_robot
from workflows.config import CONF_DIR, LabelConfig, robot_config_of


@dataclass(frozen=True)
class LabelSummary:
    """Counts of one ``cap-label`` run.

    Attributes:
        total: Output lines written (= input lines).
        captured: Labels ``True``.
        not_captured: Labels ``False``.
        unlabelled: ``captured: null`` (blank, bad JSON, invalid problem, solver error).
        out: Output file.
        plot_dir: Folder of the PNGs, when plotting.
    """

    total: int
    captured: int
    not_captured: int
    unlabelled: int
    out: Path
    plot_dir: Path | None = None


def build_labeler(cfg: LabelConfig) -> CaptureLabeler:
    """The labeler a config asks for (robot, knot spacing, QP backend)."""
    robot = load_robot(robot_config_of(cfg.robot))
    settings = CaptureSettings(dt=cfg.dt, optimizer=KinoDynamicSettings(qp_backend=cfg.qp_backend))
    return CaptureLabeler(robot, settings)


def label_line(
    labeler: CaptureLabeler, line: str, number: int, keep_trajectories: bool = False
) -> tuple[dict[str, Any], CaptureResult, Any]:
    """Label one JSONL line (``number`` counts from 1).

    Returns:
        ``(output record, result, parsed problem or None)``; never raises for bad input.
    """
    problem: Any = None
    if not line.strip():
        result = CaptureResult(None, f"invalid:line {number}: empty line")
    else:
        try:
            problem = json.loads(line)
        except json.JSONDecodeError as e:
            result = CaptureResult(None, f"invalid:line {number}: {e}")
        else:
            result = labeler.label_safely(problem, keep_trajectories=keep_trajectories)
    record: dict[str, Any] = {"line": number}
    if isinstance(problem, dict) and "id" in problem:
        record["id"] = problem["id"]
    record.update(result.to_dict())
    return record, result, problem


def run(cfg: LabelConfig, progress: bool | IO[str] = True) -> LabelSummary:
    """Label every line of ``cfg.problems`` into ``cfg.out`` (see the module docstring).

    Progress: one line per problem and a summary, to stderr (``True``), to a given stream,
    or nowhere (``False``).
    """
    log = sys.stderr if progress is True else progress or None
    problems, out = Path(cfg.problems), Path(cfg.out)
    if not problems.is_file():
        raise FileNotFoundError(f"problems: no file '{problems}'")
    plot_dir = _plot_dir(cfg, out)
    labeler = build_labeler(cfg)  # bad robot / qp_backend fail here, before any output
    with problems.open() as stream:
        n_lines = sum(1 for _ in stream)
    counts = {True: 0, False: 0, None: 0}
    used_names: set[str] = set()
    with problems.open() as source, _atomic_writer(out) as sink:
        for number, line in enumerate(source, start=1):
            record, result, problem = label_line(labeler, line, number, plot_dir is not None)
            sink.write(json.dumps(record) + "\n")
            counts[result.captured] += 1
            if plot_dir is not None:
                name = _plot_name(record, used_names)
                plot_capture(
                    result, problem if isinstance(problem, dict) else None, plot_dir / name
                )
            if log is not None:
                print(_progress_line(number, n_lines, record, counts), file=log, flush=True)
    summary = LabelSummary(n_lines, counts[True], counts[False], counts[None], out, plot_dir)
    if log is not None:
        print(
            f"wrote {out}: {summary.total} labels, {summary.captured} captured, "
            f"{summary.not_captured} not captured, {summary.unlabelled} unlabelled"
            + (f"; plots in {plot_dir}" if plot_dir else ""),
            file=log,
            flush=True,
        )
    return summary


@contextmanager
def _atomic_writer(path: Path) -> Iterator[IO[str]]:
    """Text file written to ``.tmp-<name>-*`` beside ``path``, fsynced and moved over ``path``
    on success, removed on failure (an existing ``path`` is then left as it was)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}-", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def _plot_dir(cfg: LabelConfig, out: Path) -> Path | None:
    if not cfg.plot:
        return None
    return Path(cfg.plot_dir) if cfg.plot_dir else out.parent / f"{out.stem}_plots"


def _plot_name(record: dict[str, Any], used: set[str]) -> str:
    """``<id>.png`` (unsafe characters replaced), ``line_<N>.png`` without an id or on a
    repeated id."""
    stem = f"line_{record['line']}"
    if "id" in record:
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(record["id"])).strip("._") or stem
        stem = safe if safe not in used else f"{safe}_line_{record['line']}"
    used.add(stem)
    return f"{stem}.png"


def _progress_line(
    number: int, total: int, record: dict[str, Any], counts: dict[bool | None, int]
) -> str:
    tag = f" id={record['id']}" if "id" in record else ""
    return (
        f"[{number}/{total}] line {number}{tag}: captured={record['captured']} "
        f"reason={record['reason']} ({record['solve_ms']:.0f} ms) | "
        f"captured {counts[True]}, not {counts[False]}, unlabelled {counts[None]}"
    )


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="label")
def main(dict_cfg: DictConfig) -> None:
    """Hydra entry point: config -> :class:`LabelConfig` -> :func:`run`."""
    cfg = OmegaConf.to_object(dict_cfg)
    assert isinstance(cfg, LabelConfig)
    cwd = Path(get_original_cwd())
    cfg = replace(
        cfg,
        problems=str(cwd / cfg.problems),
        out=str(cwd / cfg.out),
        plot_dir=None if cfg.plot_dir is None else str(cwd / cfg.plot_dir),
    )
    run(cfg)


if __name__ == "__main__":
    main()
