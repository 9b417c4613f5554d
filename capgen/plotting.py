"""Figures of labelled capture problems (matplotlib ``Figure`` objects, no pyplot: no display,
no global backend state).

Trajectories are drawn as the labeler solved them: in the canonical left-stance frame (a
right-stance problem is mirrored before solving), with the stance sole as contact 0.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from capgen.capture.labeler import CaptureResult
from capgen.capture.problem import CaptureMotion, capture_end_effector
from capgen.geometry import FloatArray
from capgen.kinodynamics.centroidal_state import CentroidalTrajectory

#: Normal force below which a contact counts as unloaded for the CoP [N].
MIN_NORMAL_FORCE = 1.0


def plot_capture(
    result: CaptureResult, problem: Mapping[str, Any] | None, path: str | Path
) -> Path:
    """Save a figure of one labelled problem to ``path`` (PNG) and return the path.

    With trajectories (``label(..., keep_trajectories=True)`` and an optimiser that got past
    its first dynamics pass) the figure has four panels: CoM position, momenta, normal force
    per contact, and the stance sole's CoP in the sole frame. Without, it states the reason.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    motion = result.motion_result
    trajectory = motion.centroidal if motion is not None else None
    fig = (
        _trajectory_figure(trajectory, result, problem)
        if trajectory is not None
        else _reason_figure(result)
    )
    fig.suptitle(_title(result, problem), fontsize=10)
    fig.savefig(path, dpi=110)  # a bare Figure saves through its default Agg canvas
    return path


def sole_frame(corners: FloatArray) -> tuple[FloatArray, FloatArray, float, float]:
    """Sole frame from its (4, 3) world corners ``(+L,+W), (+L,-W), (-L,-W), (-L,+W)``.

    Returns:
        ``(center, rotation_sole_to_world, half_length, half_width)`` [m].
    """
    center = corners.mean(axis=0)
    along_x = 0.5 * (corners[0] + corners[1] - corners[2] - corners[3])  # 2 L x
    along_y = 0.5 * (corners[0] + corners[3] - corners[1] - corners[2])  # 2 W y
    half_length = 0.5 * float(np.linalg.norm(along_x))
    half_width = 0.5 * float(np.linalg.norm(along_y))
    x = along_x / (2.0 * half_length)
    y = along_y / (2.0 * half_width)
    rotation = np.column_stack([x, y, np.cross(x, y)])
    return center, rotation, half_length, half_width


def normal_forces(trajectory: CentroidalTrajectory) -> FloatArray:
    """(N+1, n_contacts, 4) corner forces along each contact's normal [N]."""
    normals = np.stack([sole_frame(c)[1][:, 2] for c in trajectory.corners])  # (n_contacts, 3)
    return np.einsum("tckj,cj->tck", trajectory.forces, normals)


def cop_in_sole(trajectory: CentroidalTrajectory, contact: int = 0) -> FloatArray:
    """(N+1, 2) CoP of ``contact`` in its sole frame [m], NaN where it carries no load.

    ``cop = sum_k corner_k f_k / sum_k f_k`` with ``f_k`` the corner forces along the normal.
    """
    corners = trajectory.corners[contact]
    fn = normal_forces(trajectory)[:, contact, :]  # (N+1, 4)
    total = fn.sum(axis=1)
    loaded = total > MIN_NORMAL_FORCE
    cop_world = (fn @ corners) / np.where(loaded, total, 1.0)[:, None]
    center, rotation, _, _ = sole_frame(corners)
    cop = (cop_world - center) @ rotation  # rows: rotation^T (p - c)
    cop[~loaded] = np.nan
    return np.asarray(cop[:, :2])


def _trajectory_figure(
    trajectory: CentroidalTrajectory, result: CaptureResult, problem: Mapping[str, Any] | None
) -> Figure:
    fig = Figure(figsize=(11, 8), layout="constrained")
    axes = fig.subplots(2, 2)
    t = trajectory.times
    twins = {
        0: _plot_com(axes[0, 0], t, trajectory.com),
        1: _plot_momenta(axes[0, 1], t, trajectory),
    }
    _plot_normal_forces(
        axes[1, 0], t, trajectory, _contact_names(problem, trajectory.corners.shape[0])
    )
    _plot_cop(axes[1, 1], trajectory)
    if result.touchdown_s is not None:
        for ax in (axes[0, 0], axes[0, 1], axes[1, 0]):
            ax.axvline(result.touchdown_s, color="grey", linestyle=":", label="touch-down")
    for i, ax in enumerate((axes[0, 0], axes[0, 1], axes[1, 0])):
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        _legend(ax, twins.get(i))
    return fig


def _legend(ax: Axes, twin: Axes | None = None) -> None:
    """One legend for an axis and its right-hand twin."""
    handles, labels = ax.get_legend_handles_labels()
    if twin is not None:
        more = twin.get_legend_handles_labels()
        handles, labels = handles + more[0], labels + more[1]
    ax.legend(handles, labels, fontsize=7, loc="best", ncols=2, framealpha=0.8)


def _plot_com(ax: Axes, t: FloatArray, com: FloatArray) -> Axes:
    for i, name in enumerate("xy"):
        ax.plot(t, com[:, i], label=f"CoM {name}")
    ax.set_ylabel("CoM x, y [m]")
    ax.set_title("CoM position (canonical frame; z dashed, right axis)", fontsize=9)
    twin = ax.twinx()
    twin.plot(t, com[:, 2], color="tab:green", linestyle="--", label="CoM z")
    twin.set_ylabel("CoM z [m]", color="tab:green")
    twin.ticklabel_format(useOffset=False)
    return twin


def _plot_momenta(ax: Axes, t: FloatArray, trajectory: CentroidalTrajectory) -> Axes:
    for i, name in enumerate("xyz"):
        ax.plot(t, trajectory.linear_momentum[:, i], label=f"l {name}")
    ax.set_ylabel("linear momentum [kg m/s]")
    ax.set_title("Momenta (angular about the CoM dashed, right axis)", fontsize=9)
    twin = ax.twinx()
    for i, name in enumerate("xyz"):
        twin.plot(
            t, trajectory.angular_momentum[:, i], linestyle="--", color=f"C{i}", label=f"k {name}"
        )
    twin.set_ylabel("angular momentum [kg m$^2$/s]")
    return twin


def _plot_normal_forces(
    ax: Axes, t: FloatArray, trajectory: CentroidalTrajectory, names: list[str]
) -> None:
    per_contact = normal_forces(trajectory).sum(axis=2)  # (N+1, n_contacts)
    for c, name in enumerate(names):
        ax.plot(t, per_contact[:, c], label=name)
    ax.plot(t, per_contact.sum(axis=1), color="black", linewidth=0.8, linestyle="--", label="total")
    ax.set_ylabel("normal force [N]")
    ax.set_title("Contact normal force (sum of corner forces)", fontsize=9)


def _plot_cop(ax: Axes, trajectory: CentroidalTrajectory) -> None:
    center, rotation, half_length, half_width = sole_frame(trajectory.corners[0])
    ax.add_patch(
        Rectangle(
            (-half_length, -half_width),
            2 * half_length,
            2 * half_width,
            fill=False,
            edgecolor="black",
            label="stance sole",
        )
    )
    cop = cop_in_sole(trajectory, 0)
    com = ((trajectory.com - center) @ rotation)[:, :2]
    ax.plot(com[:, 0], com[:, 1], color="tab:grey", linestyle="--", label="CoM (projected)")
    ax.plot(cop[:, 0], cop[:, 1], color="tab:blue", linewidth=0.8)
    points = ax.scatter(
        cop[:, 0], cop[:, 1], c=trajectory.times, cmap="viridis", s=18, zorder=3, label="CoP"
    )
    ax.plot(
        com[0, 0], com[0, 1], marker="x", color="tab:red", linestyle="none", label="CoM at push"
    )
    ax.figure.colorbar(points, ax=ax, label="time [s]")
    margin = 0.05
    ax.set_xlim(
        min(-half_length, np.nanmin(com[:, 0])) - margin,
        max(half_length, np.nanmax(com[:, 0])) + margin,
    )
    ax.set_ylim(
        min(-half_width, np.nanmin(com[:, 1])) - margin,
        max(half_width, np.nanmax(com[:, 1])) + margin,
    )
    ax.set_aspect("equal")
    ax.set_xlabel("sole x [m]")
    ax.set_ylabel("sole y [m]")
    ax.set_title("Stance CoP in the sole frame", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")


def _reason_figure(result: CaptureResult) -> Figure:
    fig = Figure(figsize=(10, 4))
    ax = fig.subplots()
    ax.axis("off")
    lines = [f"No trajectories to draw: {result.reason}"]
    if result.motion_result is None and result.captured is not None:
        lines.append("(labelled without keep_trajectories=True)")
    lines += [
        f"attempts: {[list(a) for a in result.attempts]}",
        f"iterations: {result.iterations}, solve: {result.solve_ms:.0f} ms",
    ]
    text = "\n".join(textwrap.fill(line, 90) for line in lines)
    ax.text(
        0.5, 0.5, text, ha="center", va="center", fontsize=10, wrap=True, transform=ax.transAxes
    )
    return fig


def _title(result: CaptureResult, problem: Mapping[str, Any] | None) -> str:
    problem = problem if isinstance(problem, Mapping) else {}
    head = [str(problem.get("motion", "?"))]
    if "stance_foot" in problem:
        head.append(f"{problem['stance_foot']} stance")
        if problem["stance_foot"] == "right":
            head.append("(drawn mirrored to left stance)")
    if "id" in problem:
        head.insert(0, f"[{problem['id']}]")
    touchdown = "-" if result.touchdown_s is None else f"{result.touchdown_s:.2f} s"
    status = f"captured={result.captured}, reason={result.reason}, touchdown={touchdown}"
    return "\n".join([" ".join(head), textwrap.fill(status, 110)])


def _contact_names(problem: Mapping[str, Any] | None, n_contacts: int) -> list[str]:
    names = ["left_foot (stance)"] + [f"contact {c}" for c in range(1, n_contacts)]
    try:
        motion = CaptureMotion((problem or {}).get("motion"))
    except ValueError:
        return names
    capture = capture_end_effector(motion, "left")
    if capture is not None and n_contacts > 1:
        names[1] = f"{capture} (capture)"
    return names


__all__ = ["MIN_NORMAL_FORCE", "cop_in_sole", "normal_forces", "plot_capture", "sole_frame"]
