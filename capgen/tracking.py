"""Where the MLflow store is when no tracking URI is given: one rule for every command.

``cap-generate``, ``cap-train``, ``cap-validate``, ``cap-register``, ``cap-ship`` and
:meth:`captrain.inference.CapturabilityModel.load` all default to the same SQLite file, so a
model trained with the defaults is found by a load with the defaults. Pure path arithmetic:
nothing here opens or creates the store.
"""

from __future__ import annotations

from pathlib import Path

#: The default store, relative to the folder a command is started from.
DEFAULT_STORE = Path("mlruns") / "mlflow.db"


def default_tracking_uri(cwd: Path) -> str:
    """``sqlite:///<cwd>/mlruns/mlflow.db``, absolute (a relative SQLite URI means another
    store in every folder the command is started from)."""
    return f"sqlite:///{(cwd / DEFAULT_STORE).resolve()}"


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI, None for any other scheme."""
    if not uri.startswith("sqlite:///"):
        return None
    return Path(uri.removeprefix("sqlite:///").split("?", 1)[0])


__all__ = ["DEFAULT_STORE", "default_tracking_uri", "sqlite_path"]
