"""Run Python as a plain MLflow client would: this project's packages (and what only they
need) cannot be imported, so a model folder that loads here needs nothing of this checkout."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

#: Top-level modules a plain MLflow client does not have: this project's packages and the
#: libraries that only they import.
NOT_ON_A_PLAIN_CLIENT = (
    "captrain",
    "capgen",
    "capplan",
    "workflows",
    "pinocchio",
    "proxsuite",
    "piqp",
    "qpsolvers",
    "ray",
    "hydra",
    "example_robot_data",
)

_BLOCKER = f"""
import importlib.abc, sys
class _NotOnAPlainClient(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {NOT_ON_A_PLAIN_CLIENT!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (plain client)", name=name)
        return None
sys.meta_path.insert(0, _NotOnAPlainClient())
"""


def run_plain_client(code: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """Run ``code`` with ``args`` in a fresh interpreter (this venv's, with the modules of
    :data:`NOT_ON_A_PLAIN_CLIENT` refused) in ``cwd``; returns the finished process."""
    return subprocess.run(
        [sys.executable, "-c", _BLOCKER + code, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
