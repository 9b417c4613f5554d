"""Thin Hydra entry points (labeling, training, planning, demo).

Each converts its config once into dataclasses and calls a pure ``run(cfg)`` from the library
packages.
"""

__all__: list[str] = []
