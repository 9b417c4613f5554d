"""Command lines written for a person to copy: a value as a Hydra override reads it.

Used where an error or a report suggests a command (``cap-validate``'s "rerun
`cap-generate ...`") and where ``cap-register models/`` rewrites its positional folder into
an override.
"""

from __future__ import annotations

import re

#: Characters an override value may hold unquoted.
_PLAIN_VALUE = re.compile(r"^[A-Za-z0-9_./:@+~-]+$")


def override_value(value: object) -> str:
    """``value`` as a Hydra override value: booleans lower case, plain text as it is, other
    text single-quoted (quotes and trailing backslashes escaped as Hydra's grammar wants)."""
    if isinstance(value, bool):
        return str(value).lower()
    text = str(value)
    if _PLAIN_VALUE.match(text):
        return text
    escaped = re.sub(r"(\\*)'", lambda m: m[1] * 2 + "\\'", text)
    escaped = re.sub(r"(\\+)$", lambda m: m[1] * 2, escaped)
    return f"'{escaped}'"


__all__ = ["override_value"]
