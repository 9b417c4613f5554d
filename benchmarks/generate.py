"""Throughput of generation: the labeler in a plain loop vs the same shards on Ray.

    .venv/bin/python benchmarks/generate.py --json [--samples 400] [--motion zero_step]

Prints, as its last line, a JSON object with ``serial_samples_per_s`` (label_shard in a plain
loop, one process), ``ray_samples_per_s`` (the same shards through ``capgen.generation`` on an
in-process Ray with ``--workers`` CPUs, shards written to a temporary folder), ``workers``,
``efficiency`` = ray / (workers * serial) and the driver's peak memory (``driver_max_rss_mb``,
this process only, Ray's own processes excluded). The serial loop runs first, each on its own
shards of the same size; both exclude the robot/labeler start-up (one warm-up shard).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import platform
import resource
import sys
import tempfile
import time
from datetime import datetime, timezone

import ray

from capgen.capture.labeler import CaptureLabeler
from capgen.generation import (
    GenerationSettings,
    code_version,
    default_featuriser,
    default_sampler,
    generate,
    label_shard,
    plan_shards,
)
from capgen.machine import cpu_model
from capgen.robot import load_robot, load_robot_config


def main() -> None:
    """Parse arguments, run both measurements, print the JSON line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the JSON summary last")
    parser.add_argument("--samples", type=int, default=400)
    parser.add_argument("--shard-size", type=int, default=50)
    parser.add_argument("--motion", default="zero_step")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    config = load_robot_config("talos")
    robot = load_robot(config)
    sampler, featuriser = default_sampler(), default_featuriser()
    settings = GenerationSettings(args.motion, args.samples, args.seed, config, args.shard_size)
    specs = plan_shards(settings, sampler, featuriser, code_version())
    labeler = CaptureLabeler(robot, settings.capture)
    label_shard(specs[0], labeler, sampler, featuriser)  # warm-up
    t0 = time.perf_counter()
    for spec in specs:
        label_shard(spec, labeler, sampler, featuriser)
    serial = args.samples / (time.perf_counter() - t0)
    print(f"serial: {serial:.1f} samples/s", file=sys.stderr)
    ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
    try:
        with tempfile.TemporaryDirectory() as out:
            warm = GenerationSettings(args.motion, args.workers * 2, args.seed + 1, config, 1)
            generate([warm], out + "/warm", progress=False)  # workers build their models
            t1 = time.perf_counter()
            generate([settings], out + "/run", progress=False)
            parallel = args.samples / (time.perf_counter() - t1)
    finally:
        ray.shutdown()
    result = {
        "motion": args.motion,
        "samples": args.samples,
        "shard_size": args.shard_size,
        "serial_samples_per_s": round(serial, 2),
        "ray_samples_per_s": round(parallel, 2),
        "workers": args.workers,
        "efficiency": round(parallel / (args.workers * serial), 3),
        "driver_max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "machine": {
            "platform": platform.platform(),
            "cpu_model": cpu_model() or platform.machine(),
            "cpu_count": os.cpu_count(),
        },
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>22}: {value}")


if __name__ == "__main__":
    main()
