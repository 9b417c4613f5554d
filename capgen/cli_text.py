"""Command lines written for a person to copy: a value as a Hydra override reads it.

Used where an error or a report suggests a command (``cap-validate``'s "rerun
`cap-generate ...`") and where ``cap-register models/`` rewrites its positional folder into
an override.
"""

from __future__ import annotations

import re
import shlex

#: Characters an override value may hold unquoted (not ``~``, which Hydra's lexer refuses
#: inside a value, nor ``,``, which makes a sweep).
_PLAIN_VALUE = re.compile(r"^[A-Za-z0-9_./:@+-]+$")


def override_value(value: object) -> str:
    """``value`` as a Hydra override value: None as ``null``, booleans lower case, numbers as
    they print, lists as ``[a,b]``, plain text as it is, other text single-quoted (quotes and
    trailing backslashes escaped as Hydra's grammar wants)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list | tuple):
        return "[" + ",".join(override_value(v) for v in value) + "]"
    text = str(value)
    if _PLAIN_VALUE.match(text):
        return text
    escaped = re.sub(r"(\\*)'", lambda m: m[1] * 2 + "\\'", text)
    escaped = re.sub(r"(\\+)$", lambda m: m[1] * 2, escaped)
    return f"'{escaped}'"


def shell_command(program: str, overrides: list[str]) -> str:
    """A command line a POSIX shell gives back as ``program`` and ``overrides`` (each word
    quoted for the shell where it needs it; the Hydra quoting inside is kept)."""
    return " ".join([program, *(shlex.quote(word) for word in overrides)])


__all__ = ["override_value", "shell_command"]
