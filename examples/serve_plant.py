"""A MuJoCo plant driven in real time by ``riskdr serve`` (docs/robot.md).

Start a server, then the plant in another shell::

    riskdr serve --task pusht --risk min --domains 16 --backend mujoco
    python examples/serve_plant.py --address 127.0.0.1:50051 --seconds 5

The plant is native MuJoCo stepping the task's model at its own timestep (``--plant-dt``),
paced by the wall clock. Every ``--send-period`` seconds of plant time it streams its state
(timestamped with the plant's time) to the server as the writer and takes the latest plan
back; at every step it applies that plan's tape evaluated at the current plant time
(``ServedPlan.control``). It prints one summary line (and writes it as JSON with
``--json``): the replan rate it saw (plan ids per second of wall time), the plans' ages,
how far the plant lagged the wall clock, and the task's errors before and after.
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

import riskdr_core as rd


def _open_stream(client: rd.PlanClient, t: float, qpos: np.ndarray, qvel: np.ndarray,
                 wait: float) -> tuple[object, rd.ServedPlan]:
    """A state stream whose first state the server accepted (the writer lease may be held
    by another client for a while: retry until ``wait`` seconds have passed)."""
    give_up = time.monotonic() + wait
    while True:
        stream = client.stream()
        try:
            return stream, stream.send(t, qpos, qvel)
        except rd.ServeError as exc:
            stream.close()
            if exc.code != "FAILED_PRECONDITION" or time.monotonic() > give_up:
                raise
            time.sleep(0.1)


def drive(address: str, task_name: str, seconds: float, plant_dt: float,
          send_period: float, seed: int, client_id: str, lease_wait: float = 10.0
          ) -> dict[str, object]:
    """Drive the plant for ``seconds`` of wall-clock time; returns the summary."""
    import jax

    task = rd.load("tasks", task_name)
    model = task.make_model(plant_dt)
    data = mujoco.MjData(model)
    k_init = jax.random.split(jax.random.PRNGKey(seed), 4)[0]  # as `riskdr run --seed`
    q0, v0 = task.initial_state(k_init)
    data.qpos[:], data.qvel[:] = np.asarray(q0), np.asarray(v0)
    mujoco.mj_forward(model, data)
    errors0 = {k: float(v) for k, v in task.errors(data.qpos, data.qvel).items()}
    client = rd.PlanClient(address, client_id=client_id)
    info = client.info
    if (info.nq, info.nv, info.nu) != (model.nq, model.nv, model.nu):
        raise SystemExit(f"the server plans {info.task} (nq {info.nq}, nv {info.nv}, nu "
                         f"{info.nu}), not this plant's {task_name}")
    steps = max(1, round(send_period / plant_dt))
    stream, plan = _open_stream(client, data.time, data.qpos, data.qvel, lease_wait)
    start = time.monotonic() - data.time  # the plant's time is wall time since start
    seen: list[tuple[float, int]] = []
    ages, lags, behind = [], [], []
    stale = sends = 0
    effort = 0.0  # sum over steps of the mean |u|
    hold = np.clip(np.zeros(model.nu), info.ctrl_low, info.ctrl_high)
    try:
        while data.time < seconds:
            for _ in range(steps):  # one send period of plant time, the plan at each step
                data.ctrl[:] = plan.control(data.time) if plan.ready else hold
                effort += float(np.abs(data.ctrl).mean())
                mujoco.mj_step(model, data)
            wall = time.monotonic() - start
            if wall < data.time:  # ahead of the wall clock: wait for it
                time.sleep(data.time - wall)
            lags.append(max(0.0, time.monotonic() - start - data.time))
            plan = stream.send(data.time, data.qpos, data.qvel)
            sends += 1
            if plan.ready:
                if not seen:
                    print(f"plant: first plan {plan.plan_id} at t = {data.time:.3f} s",
                          flush=True)
                seen.append((time.monotonic(), plan.plan_id))
                ages.append(plan.age)
                behind.append(data.time - plan.state_time)
                stale += bool(plan.stale)
    finally:
        stream.close()
        client.close()
    errors = {k: float(v) for k, v in task.errors(data.qpos, data.qvel).items()}
    span = seen[-1][0] - seen[0][0] if len(seen) > 1 else 0.0
    pct = lambda xs, q: float(np.percentile(xs, q)) if xs else float("nan")  # noqa: E731
    return {"task": task_name, "seconds": float(data.time), "sends": sends,
            "plans_seen": len({i for _, i in seen}),
            "first_plan": seen[0][1] if seen else 0, "last_plan": seen[-1][1] if seen else 0,
            "replan_rate": (seen[-1][1] - seen[0][1]) / span if span > 0 else 0.0,
            "server_rate": plan.replan_rate, "age_p50": pct(ages, 50), "age_p95": pct(ages, 95),
            "age_max": max(ages, default=float("nan")), "stale": stale,
            "plan_behind_p50": pct(behind, 50), "lag_max": max(lags, default=0.0),
            "ctrl_abs_mean": effort / max(1, sends * steps),
            "errors_start": errors0, "errors_end": errors}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--address", default="127.0.0.1:50051")
    ap.add_argument("--task", default="pusht")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--plant-dt", type=float, default=0.001, help="the plant's timestep")
    ap.add_argument("--send-period", type=float, default=0.01,
                    help="seconds of plant time between two states sent")
    ap.add_argument("--seed", type=int, default=1,
                    help="the initial state is that of `riskdr run --seed SEED`")
    ap.add_argument("--client-id", default="plant")
    ap.add_argument("--json", default=None, help="write the summary here")
    args = ap.parse_args()
    out = drive(args.address, args.task, args.seconds, args.plant_dt, args.send_period,
                args.seed, args.client_id)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    errs = ", ".join(f"{k} {out['errors_start'][k]:.3f} -> {v:.3f}"
                     for k, v in out["errors_end"].items())
    print(f"plant: {out['seconds']:.2f} s, {out['sends']} states sent, replan rate "
          f"{out['replan_rate']:.1f} Hz, plan age p50 {out['age_p50'] * 1e3:.1f} ms "
          f"(p95 {out['age_p95'] * 1e3:.1f}), {out['stale']} stale, max lag "
          f"{out['lag_max'] * 1e3:.1f} ms | {errs}")


if __name__ == "__main__":
    main()
