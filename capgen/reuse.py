"""Reuse the labels of a dataset labelled with a smaller iteration budget.

The kino-dynamic optimiser (:mod:`capgen.kinodynamics.optimizer`) stops iterating when
dynamics and kinematics agree with no torque near miss, or when they are too far apart to
agree; its *iteration budget* is ``max_iterations``, ``torque_slack`` and
``consensus_slack`` (:data:`BUDGET_FIELDS`). A larger budget iterates on exactly where the
smaller one stopped: each iteration depends only on the ones before it, and the larger
budget's "go on" condition contains the smaller one's (a near miss up to a larger factor, a
consensus gap up to a larger factor, more iterations). So an attempt the smaller budget
decided before its loop stopped (the initial state, a swing pose that cannot be reached, a
dynamics pass that cannot come to rest, a failed solver, or a motion that passed every
check) comes out the same; only the verdicts read after the loop stops can change
(:data:`BUDGET_REASONS`: ``kinematics_unreachable``, ``no_consensus``, ``torque_limit``).

The labeler keeps, of a one-step problem's touch-down attempts, the first capture, else the
attempt that got furthest through the checks, and these three reasons are the furthest a
failed attempt gets. Hence, per stored row (:func:`reuse_action`):

- not captured, reason outside :data:`BUDGET_REASONS`: no attempt can change: copied;
- captured at the first touch-down time (or zero-step): copied;
- captured at a later touch-down time: an earlier attempt may now capture, so only the
  earlier touch-down times are tried (``earlier``), the stored capture kept if none does;
- a reason in :data:`BUDGET_REASONS`, or undecided (``captured`` null): labelled again.

The rest of a dataset's settings must be the same (:func:`check_reusable`), and so must the
labeler's code: that cannot be read from a manifest, so the first and every
:data:`REUSE_CHECK_EVERY`-th row that could be copied is labelled again and compared; a
disagreement is counted, and every other row of the shard that kept a stored label is then
labelled again too. The argument needs ``early_exit`` (a dynamics pass that
cannot come to rest ends the run inside the loop): without it ``dynamics_infeasible`` is a
verdict after the loop, so reuse is refused. So is a one-step foot dataset labelled with
``capture.foot_swing_retry_weights`` (labeler v10): a capture there may come from a retry at
another weight, and a shard does not record which, so a larger budget at the first weight
could capture at another touch-down; such a dataset is labelled in full.
``cap-generate reuse=DIR`` uses this to give a
dataset a larger budget in a fraction of a full labelling's time (only the rows whose label
can change are labelled again). The copied rows keep the source's ``solve_ms``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from capgen.errors import CapgenError

#: Fields of ``KinoDynamicSettings`` (``settings.capture.optimizer``) a reusing run may raise.
BUDGET_FIELDS: tuple[str, ...] = ("max_iterations", "torque_slack", "consensus_slack")
#: Stored reasons whose label a larger iteration budget can change.
BUDGET_REASONS: frozenset[str] = frozenset(
    {"kinematics_unreachable", "no_consensus", "torque_limit"}
)
#: The counts of a reused shard's rows (file metadata and the manifest's ``reuse`` entry).
REUSE_COUNTS: tuple[str, ...] = ("copied", "earlier", "relabelled", "checked", "mismatches")
#: Every this-many-th copied row of a shard is labelled again and compared (the check that
#: the source was labelled by the same labeler code) [-].
REUSE_CHECK_EVERY = 50
#: Settings that may differ from the source's besides the budget: they change no label
#: (``samples``: a longer or shorter dataset of the same shards).
_FREE_FIELDS = frozenset({"samples"})
#: The settings a ``cap-generate`` run can change: top-level fields and whole subtrees (the
#: robot config), and ``capture.*`` fields by their dotted names, each with its command-line
#: argument. A difference elsewhere is a labeler version's default, which no command line
#: can match.
_CLI_ROOTS = frozenset({"motion", "seed", "shard_size", "robot"})
_CLI_FIELDS = {"capture.dt": "dt", "capture.optimizer.qp_backend": "qp_backend"}

ReuseAction = Literal["copy", "earlier", "relabel"]


class ReuseError(CapgenError):
    """A source dataset whose labels cannot be reused for this run's settings."""


@dataclass(frozen=True)
class StoredLabel:
    """The label columns of one stored row."""

    captured: bool | None
    reason: str
    touchdown_s: float | None
    solve_ms: float


def reuse_action(label: StoredLabel, touchdown_times: Sequence[float]) -> ReuseAction:
    """What a larger budget must do with a stored row (see the module docstring)."""
    if label.captured is None or label.reason in BUDGET_REASONS:
        return "relabel"
    touchdown = label.touchdown_s
    if label.captured and touchdown is not None and earlier_touchdowns(touchdown, touchdown_times):
        return "earlier"
    return "copy"


def earlier_touchdowns(touchdown_s: float, touchdown_times: Sequence[float]) -> tuple[float, ...]:
    """The touch-down times the labeler tries before ``touchdown_s``, in its order."""
    return tuple(t for t in touchdown_times if t < touchdown_s - 1e-9)


def check_reusable(source: Mapping[str, Any], settings: Mapping[str, Any], where: str) -> None:
    """Refuse a source manifest whose labels a run of ``settings`` (``asdict`` of its
    ``GenerationSettings``) cannot reuse: any difference but ``samples`` and a budget field
    raised (:data:`BUDGET_FIELDS`) is named, with what to do. ``where``: the source folder
    (for the message)."""
    stored = source.get("settings")
    if not isinstance(stored, Mapping):
        raise ReuseError(f"reuse: {where} has a manifest without settings; it cannot be reused")
    as_stored = json.loads(json.dumps(settings))  # tuples as lists, as the manifest has them
    if not as_stored.get("capture", {}).get("optimizer", {}).get("early_exit", True):
        raise ReuseError(
            "reuse: capture.optimizer.early_exit=False: then a larger budget can change any "
            "dynamics_infeasible label; reuse needs early_exit=True, or generate without reuse"
        )
    retry = as_stored.get("capture", {}).get("foot_swing_retry_weights") or []
    if as_stored.get("motion") == "one_step_foot" and retry:
        raise ReuseError(
            f"reuse: one_step_foot with capture.foot_swing_retry_weights={retry}: a stored "
            "capture does not record which swing weight found it, so a larger budget can "
            "move its touch-down; generate the one-step foot without reuse"
        )
    for path, old, new in settings_differences(stored, as_stored, ()):
        name = ".".join(path)
        if len(path) == 1 and path[0] in _FREE_FIELDS:
            continue
        budget = path[:2] == ("capture", "optimizer") and len(path) == 3
        if budget and path[2] in BUDGET_FIELDS:
            if isinstance(old, (int, float)) and isinstance(new, (int, float)) and new >= old:
                continue
            raise ReuseError(
                f"reuse: {where} was labelled with {name}={old}, this run has {new}: a "
                "smaller iteration budget can change any label; reuse only a dataset of a "
                "budget at most this run's, or generate without reuse"
            )
        argument = path[0] if path[0] in _CLI_ROOTS else _CLI_FIELDS.get(name)
        remedy = (
            f"set cap-generate's {argument} as the source had it"
            if argument
            else f"{name} is no cap-generate setting (the source was labelled by another "
            "labeler version): label with the checkout that made the source"
        )
        raise ReuseError(
            f"reuse: {where} was labelled with {name}={short_repr(old)}, this run has "
            f"{short_repr(new)}: only a larger iteration budget ({', '.join(BUDGET_FIELDS)}) "
            f"keeps labels; {remedy}, or generate without reuse"
        )


def short_repr(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (for messages that quote settings)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def settings_differences(
    old: Any, new: Any, path: tuple[str, ...] = ()
) -> list[tuple[tuple[str, ...], Any, Any]]:
    """``(path, old, new)`` of every leaf where two JSON trees differ (a list is a leaf), e.g.
    two manifests' ``settings``."""
    if isinstance(old, Mapping) and isinstance(new, Mapping):
        found = []
        for key in sorted(set(old) | set(new)):
            found += settings_differences(old.get(key), new.get(key), (*path, str(key)))
        return found
    return [] if old == new else [(path, old, new)]


__all__ = [
    "BUDGET_FIELDS",
    "BUDGET_REASONS",
    "REUSE_CHECK_EVERY",
    "REUSE_COUNTS",
    "ReuseAction",
    "ReuseError",
    "StoredLabel",
    "check_reusable",
    "earlier_touchdowns",
    "reuse_action",
    "settings_differences",
]
