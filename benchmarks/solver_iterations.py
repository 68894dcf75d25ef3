"""Push-T (``pusht``): do backends and tape rankings depend on the solver iterations?

Usage: ``python benchmarks/solver_iterations.py K H ITERS`` (e.g. ``16 50 1,4,10``).
For each ``solver_iterations`` value, rolls out ``K`` tapes of ``H`` steps (zero-order, 6
knots, sigma 0.4 around a push towards the block) in 4 Table III domains from 3 Table IV
starts with MJX and with MuJoCo C, and prints the largest relative difference of a tape's
total cost and how often the best tape (argmin over K) is the same; then, in MuJoCo C, the
same against the largest ``ITERS`` value, with the mean Spearman rank correlation of the
tapes' totals.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

import riskdr_core as rd
from riskdr_core.episode.core import theta_fields

R, STARTS = 4, 3


def _tapes(task, seed: int, k: int, h: int):
    q, v = task.initial_state(jax.random.key(seed))
    d = q[0:2] - q[3:5]
    d = d / jnp.linalg.norm(d)
    knots = 0.3 * d + 0.4 * jax.random.normal(jax.random.key(100 + seed), (k, 6, 2))
    return q, v, jnp.clip(jnp.repeat(knots, -(-h // 6), axis=1)[:, :h], -1.0, 1.0)


def _ranks(x: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(x)).astype(np.float64)


def main(k: int, h: int, iters: list[int]) -> None:
    totals = {}
    for it in iters:
        task = rd.load("tasks", "pusht", solver_iterations=it)
        sampler = rd.load("samplers", "pusht")
        model = task.make_model(0.01)
        fields = theta_fields(sampler, model)
        mjx_ro = rd.load("backends", "mjx").make_rollout(task, model, fields)
        c_ro = rd.load("backends", "mujoco").make_rollout(task, model, fields)
        theta = sampler.sample(jax.random.PRNGKey(3), model, R)
        run = jax.jit(mjx_ro.run)
        for seed in range(STARTS):
            q, v, u = _tapes(task, seed, k, h)
            a = [np.asarray(x, np.float64) for x in run(mjx_ro.prepare(theta), q, v, u,
                                                         task.params)]
            b = [np.asarray(x, np.float64) for x in c_ro.run(c_ro.prepare(theta), q, v, u,
                                                              task.params)]
            ja, jb = a[0].sum(-1) + a[1], b[0].sum(-1) + b[1]
            totals[it, seed] = jb
            rel = np.max(np.abs(ja - jb) / np.abs(jb))
            same = np.mean(np.argmin(ja, 0) == np.argmin(jb, 0))
            print(f"iters={it} start={seed}: max rel |J_mjx - J_C| = {rel:.2e}, argmin over "
                  f"K agrees in {same:.0%} of {R} domains", flush=True)
    ref = max(iters)
    for it in iters:
        if it == ref:
            continue
        for seed in range(STARTS):
            j, jr = totals[it, seed], totals[ref, seed]
            rel = np.max(np.abs(j - jr) / np.abs(jr))
            same = np.mean(np.argmin(j, 0) == np.argmin(jr, 0))
            rho = np.mean([np.corrcoef(_ranks(j[:, r]), _ranks(jr[:, r]))[0, 1]
                           for r in range(R)])
            print(f"C: iters={it} vs {ref} start={seed}: max rel dJ = {rel:.2e}, argmin "
                  f"same in {same:.0%} of domains, mean Spearman rho {rho:.3f}", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), [int(x) for x in sys.argv[3].split(",")])
