"""Command lines written for a person to copy: Hydra reads each value back as it was, and a
shell gives back each word."""

from __future__ import annotations

import shlex

import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser

from capgen.cli_text import override_value, shell_command


@pytest.mark.parametrize(
    "value",
    ["/data/capture", "/tmp/a~b", "/data/run,2", "it's", "two words", "ünï", "back\\", "x=y"],
)
def test_a_text_value_reads_back_as_itself(value: str) -> None:
    (override,) = OverridesParser.create().parse_overrides([f"out={override_value(value)}"])
    assert override.value() == value


def test_other_values_and_the_shell() -> None:
    assert override_value(None) == "null" and override_value(True) == "true"
    assert override_value([0.1, [1, 2]]) == "[0.1,[1,2]]"
    (override,) = OverridesParser.create().parse_overrides(["x=" + override_value([0.1, None])])
    assert override.value() == [0.1, None]
    words = ["motion=all", f"out={override_value('/d/it' + chr(39) + 's, 2')}"]
    assert shlex.split(shell_command("cap-generate", words)) == ["cap-generate", *words]
