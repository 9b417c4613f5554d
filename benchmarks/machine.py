"""What a benchmark record says about the machine it ran on."""

from __future__ import annotations

import platform


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; the architecture where that is missing), so
    that a record says which CPU gave it: machines of one kind here have been both Intel Xeon
    and AMD EPYC, whose figures are not comparable in ms."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
