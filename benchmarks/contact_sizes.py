"""Contacts and constraint rows per physics step of each registered task (native MuJoCo).

The cost of one batched physics step on a throughput-bound GPU grows with the constraint
problem each world solves: its contacts (``ncon``) and constraint rows (``nefc``; a pyramidal
contact of condim 3 is 4 rows). This counts both over open-loop rollouts of the planner's
model (``planner.dt``) from the task's initial states, under piecewise-constant random
controls held for ``--hold`` steps, and prints one markdown row per task.

    python benchmarks/contact_sizes.py                    # every registered task
    python benchmarks/contact_sizes.py --task pusht --task pusht_floor --episodes 16
"""

from __future__ import annotations

import argparse

import jax
import mujoco
import numpy as np

import riskdr_core as rd


def contact_sizes(name: str, episodes: int, steps: int, hold: int, dt: float,
                  seed: int = 0) -> dict[str, float]:
    """Mean and max ``ncon`` and ``nefc`` over ``episodes × steps`` steps of task ``name``."""
    task = rd.load("tasks", name)
    model = task.make_model(dt)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    low, high = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    ncon, nefc = [], []
    for ep in range(episodes):
        qpos, qvel = task.initial_state(jax.random.PRNGKey(seed + ep))
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:] = np.asarray(qpos), np.asarray(qvel)
        mujoco.mj_forward(model, data)
        for t in range(steps):
            if t % hold == 0:
                data.ctrl[:] = rng.uniform(low, high)
            mujoco.mj_step(model, data)
            ncon.append(data.ncon)
            nefc.append(data.nefc)
    return {"nv": model.nv, "iterations": model.opt.iterations,
            "ls_iterations": model.opt.ls_iterations,
            "ncon_mean": float(np.mean(ncon)), "ncon_max": int(np.max(ncon)),
            "nefc_mean": float(np.mean(nefc)), "nefc_max": int(np.max(nefc))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", action="append", help="task name (repeatable; default: all)")
    parser.add_argument("--episodes", type=int, default=8, help="initial states per task")
    parser.add_argument("--steps", type=int, default=300, help="physics steps per episode")
    parser.add_argument("--hold", type=int, default=20, help="steps a random control is held")
    parser.add_argument("--dt", type=float, default=0.01, help="timestep (planner.dt)")
    args = parser.parse_args()
    names = args.task or [info.name for info in rd.available("tasks")]
    print("| task | nv | Newton iterations (ls) | contacts mean (max) "
          "| constraint rows mean (max) |")
    print("|---|---|---|---|---|")
    for name in names:
        s = contact_sizes(name, args.episodes, args.steps, args.hold, args.dt)
        print(f"| `{name}` | {s['nv']} | {s['iterations']} ({s['ls_iterations']}) | "
              f"{s['ncon_mean']:.1f} ({s['ncon_max']}) | {s['nefc_mean']:.1f} ({s['nefc_max']}) |")


if __name__ == "__main__":
    main()
