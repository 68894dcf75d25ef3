"""Time the planner step and whole vmapped episodes per R, and the peak device memory.

Usage: ``python benchmarks/episode_timing.py R1,R2,... [SEEDS]`` (e.g. ``1,4,16,64 20``).
Prints one JSON object per R: ``compile_s``, ``replan_ms`` (median of 10), and with SEEDS a
0.5 s episode of SEEDS seeds in one jitted ``vmap`` (``episode_run_s``, 25 replans), plus
``peak_GiB`` where the device reports memory stats (GPUs do).
"""

from __future__ import annotations

import json
import sys
import time

import jax
import numpy as np

from riskdr_core.episode.core import seed_keys
from riskdr_core.experiment import build
from riskdr_core.experiment.config import validate_run


def main(domains: list[int], seeds: int | None) -> None:
    print(jax.devices(), flush=True)
    for R in domains:
        cfg = validate_run({"planner": {"samples": 128}, "episode": {"domains": R,
                                                                    "seconds": 0.5}})
        ep = build.build_episode(cfg)
        params = ep.planner.default_params()
        setup = ep.setup(jax.random.PRNGKey(1))
        models = ep.planner.rollout.prepare(setup.theta_domains)
        step = jax.jit(ep.planner.step)
        state = ep.planner.init(params)

        args = (state, params, models, setup.qpos0, setup.qvel0)

        def once(i: int, step=step, args=args) -> float:
            t = time.perf_counter()
            jax.block_until_ready(step(*args, jax.random.PRNGKey(i)))
            return time.perf_counter() - t

        row = {"R": R, "K": 128, "compile_s": once(0),
               "replan_ms": 1e3 * float(np.median([once(i) for i in range(1, 11)]))}
        if seeds:
            run = ep.compiled_run()
            keys = seed_keys(range(1, seeds + 1))
            t = time.perf_counter()
            jax.block_until_ready(run(keys, params))
            row["episode_compile_plus_run_s"] = time.perf_counter() - t
            t = time.perf_counter()
            jax.block_until_ready(run(keys, params))
            row["episode_run_s"] = time.perf_counter() - t
            row["seeds"] = seeds
        stats = jax.devices()[0].memory_stats() or {}
        if "peak_bytes_in_use" in stats:
            row["peak_GiB"] = stats["peak_bytes_in_use"] / 2**30
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main([int(x) for x in sys.argv[1].split(",")], int(sys.argv[2]) if len(sys.argv) > 2
         else None)
