"""What a record says about the machine that made it (manifests, benchmark figures)."""

from __future__ import annotations


def cpu_model() -> str | None:
    """This machine's CPU model name from ``/proc/cpuinfo`` (``None`` where there is none).

    Recorded because labels are deterministic on one machine but not bit-for-bit across CPU
    families (one of 5,000 one-step labels differed between an Intel Xeon and an AMD EPYC VM,
    docs/benchmarks.md), and timings of different CPUs are not comparable in ms.
    """
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip() or None
    except OSError:
        pass
    return None
