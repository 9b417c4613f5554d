"""``cap-label``: the JSONL contract, atomic output, the console entry and Hydra's config checks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from workflows.config import CONF_DIR, LabelConfig, robot_config_of
from workflows.label import run

CAPTURED = {
    "id": "push-18",
    "motion": "zero_step",
    "stance_foot": "left",
    "stance_foot_pose": [0, 0.085, 0, 0, 0, 0],
    "com_position": [0, 0.085, 0.86],
    "linear_momentum": [18, 0, 0],
}


def _problem(**changes: object) -> str:
    return json.dumps({**CAPTURED, **changes})


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(line + "\n" for line in lines))
    return path


def _read(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_one_label_per_line_in_order(tmp_path: Path) -> None:
    problems = _write(
        tmp_path / "in.jsonl",
        [
            _problem(),
            '{"motion": "zero_step", ',  # truncated JSON
            _problem(id="bad-motion", motion="two_step"),
            _problem(id=None, linear_momentum=["NaN", 0, None]),
        ],
    )
    summary = run(LabelConfig(problems=str(problems), out=str(tmp_path / "out.jsonl")), False)

    labels = _read(tmp_path / "out.jsonl")
    assert [label["line"] for label in labels] == [1, 2, 3, 4]
    assert [label["captured"] for label in labels] == [True, None, None, None]
    assert labels[0]["reason"] == "captured"
    assert labels[0]["id"] == "push-18"
    assert labels[1]["reason"].startswith("invalid:line 2: ")
    assert "id" not in labels[1]
    assert labels[2]["id"] == "bad-motion"
    assert labels[2]["reason"].startswith("invalid:motion: 'two_step' is not one of")
    assert labels[3]["reason"].startswith("invalid:linear_momentum: ")
    for label in labels:
        assert {"captured", "reason", "touchdown_s", "solve_ms", "attempts"} <= label.keys()
    counts = (summary.total, summary.captured, summary.not_captured, summary.unlabelled)
    assert counts == (4, 1, 0, 3)


def test_blank_line_gets_a_label(tmp_path: Path) -> None:
    problems = _write(tmp_path / "in.jsonl", ["", _problem(linear_momentum=[0, 180, 0])])
    run(LabelConfig(problems=str(problems), out=str(tmp_path / "out.jsonl")), False)

    blank, pushed = _read(tmp_path / "out.jsonl")
    assert blank["captured"] is None
    assert blank["reason"] == "invalid:line 1: empty line"
    assert pushed["captured"] is False
    assert pushed["reason"] == "dynamics_infeasible"


def test_failed_run_keeps_the_previous_output(tmp_path: Path) -> None:
    out = tmp_path / "out.jsonl"
    out.write_text("previous labels\n")
    not_a_folder = tmp_path / "plots"
    not_a_folder.write_text("a file where the plot folder should be")
    cfg = LabelConfig(
        problems=str(_write(tmp_path / "in.jsonl", [_problem(), _problem()])),
        out=str(out),
        plot=True,
        plot_dir=str(not_a_folder),
    )
    with pytest.raises(OSError):
        run(cfg, False)

    assert out.read_text() == "previous labels\n"
    assert not list(tmp_path.glob(".tmp-*"))


def test_plot_true_saves_one_png_per_line(tmp_path: Path) -> None:
    problems = _write(tmp_path / "in.jsonl", [_problem(id="a/b"), "not json"])
    summary = run(
        LabelConfig(problems=str(problems), out=str(tmp_path / "out.jsonl"), plot=True), False
    )

    assert summary.plot_dir == tmp_path / "out_plots"
    assert sorted(p.name for p in summary.plot_dir.iterdir()) == ["a_b.png", "line_2.png"]


def test_missing_input_names_the_field(tmp_path: Path) -> None:
    cfg = LabelConfig(problems=str(tmp_path / "nope.jsonl"), out=str(tmp_path / "out.jsonl"))
    with pytest.raises(FileNotFoundError, match="problems: no file"):
        run(cfg, False)
    assert not (tmp_path / "out.jsonl").exists()


def test_compose_selects_the_robot_group() -> None:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        dict_cfg = compose("label", overrides=["problems=in.jsonl", "out=o.jsonl", "robot=g1"])
    cfg = OmegaConf.to_object(dict_cfg)

    assert isinstance(cfg, LabelConfig)
    assert (cfg.problems, cfg.dt, cfg.plot, cfg.qp_backend) == ("in.jsonl", 0.1, False, "piqp")
    assert robot_config_of(cfg.robot).name == "g1"


def _cap_label(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).parent / "cap-label"
    assert script.is_file(), "console script missing: pip install --no-deps -e ."
    return subprocess.run(
        [str(script), *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def test_console_script_with_relative_paths(tmp_path: Path) -> None:
    _write(tmp_path / "in.jsonl", [_problem(), "[1, 2]"])
    done = _cap_label("problems=in.jsonl", "out=labels/out.jsonl", cwd=tmp_path)

    assert done.returncode == 0, done.stderr
    labels = _read(tmp_path / "labels" / "out.jsonl")
    assert [label["captured"] for label in labels] == [True, None]
    assert labels[1]["reason"].startswith("invalid:problem: expected a JSON object")
    assert "[2/2] line 2" in done.stderr
    assert (tmp_path / "outputs" / "label").is_dir()  # Hydra's run folder, not a chdir


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("problem=in.jsonl", "Key 'problem' not in 'LabelConfig'"),
        ("dt=fast", "Value 'fast' of type 'str' could not be converted to Float"),
        ("robot=taloss", "Could not find 'robot/taloss'"),
    ],
)
def test_bad_config_fails_with_hydra_message(tmp_path: Path, override: str, message: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "workflows.label", "problems=in.jsonl", "out=o.jsonl", override],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode != 0
    assert message in done.stderr
    assert not (tmp_path / "o.jsonl").exists()
