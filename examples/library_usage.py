# %% [markdown]
# # riskdr as a library
#
# Tutorial "Use riskdr from Python" (docs/tutorials/library.md), notebook-style: run it as a
# script (`python examples/library_usage.py --out results/library`) or open it as cells
# (`# %%`) in VS Code / Jupyter. It loads plugins, builds one closed-loop episode from a
# RunConfig (on any backend: `--backend mjx`, `mujoco` or `warp`), runs several seeds for
# three risk operators *without recompiling*, computes the paper's metrics and plots the
# block position error over time (± SE).

# %%
import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import riskdr_core as rd

ap = argparse.ArgumentParser(description="riskdr as a library")
ap.add_argument("--out", type=Path, default=Path("results/library_usage"))
ap.add_argument("--samples", type=int, default=64, help="K sampled tapes")
ap.add_argument("--horizon", type=float, default=0.5, help="planning horizon T [s]")
ap.add_argument("--domains", type=int, default=8, help="R randomized domains")
ap.add_argument("--seconds", type=float, default=3.0, help="simulated seconds")
ap.add_argument("--seeds", type=int, default=4, help="trial seeds 1..S")
ap.add_argument("--backend", default="mjx", help="rollout backend: mjx, mujoco or warp")
args, _ = ap.parse_known_args()  # "known": Jupyter passes its own flags

# %% [markdown]
# ## 1. Plugins
# Everything concrete is a plugin found by entry point. Listing reads metadata only;
# `rd.load` imports one plugin, validates its config and returns the protocol object.

# %%
for info in rd.available("risk"):
    print(f"risk {info.name:10s} from {info.distribution} {info.version}")
cvar = rd.load("risk", "cvar", alpha=0.5)
costs = jnp.array([[1.0, 2.0, 3.0, 10.0],    # (K = 2 tapes, R = 4 domains)
                   [4.0, 4.0, 4.0, 4.0]])
print("CVaR_0.5 of each tape:", cvar(costs))  # mean of the 2 worst domains: [6.5, 4.0]

# %% [markdown]
# ## 2. A run config
# The same schema as a TOML run file (`docs/reference/configuration.md`); unknown keys and
# out-of-range values raise `riskdr_core.ConfigError`.

# %%
cfg = rd.validate_run({
    "task": {"name": "pusht"},
    "backend": {"name": args.backend},
    "algorithm": {"name": "predictive_sampling", "config": {"sigma": 0.4}},
    "planner": {"samples": args.samples, "horizon": args.horizon},
    "episode": {"domains": args.domains, "seconds": args.seconds},
})
print(cfg.model_dump_json(indent=1, include={"planner", "episode"}))

# %% [markdown]
# ## 3. One compiled episode, three risk operators
# `build_episode` takes a *bank* of risk operators; `PlannerParams.risk_index` picks one at
# run time (`lax.switch`), so every operator of the bank shares one compilation. The backend
# picks the episode: one jitted program (`mjx`, `warp`) or jitted planner parts around
# native MuJoCo on the host (`mujoco`); both run all seeds at once.

# %%
names = ["mean", "max", "min"]
risks = [rd.load("risk", n) for n in names]
episode = rd.build_episode(cfg, risks=risks)
run = episode.compiled_run()  # all seeds at once (jax.jit(episode.run) where jittable)
keys = rd.seed_keys(range(1, args.seeds + 1))

results = {}
for i, name in enumerate(names):
    params = episode.planner.default_params(risk_index=i)
    t0 = time.perf_counter()
    results[name] = jax.block_until_ready(run(keys, params))
    print(f"{name:5s}: {time.perf_counter() - t0:6.1f} s for {args.seeds} seeds"
          + ("  (includes the one compile)" if i == 0 else ""))

# %% [markdown]
# ## 4. The seed tree
# `key = PRNGKey(seed)`; `k_init, k_true, k_domains, k_plan = split(key, 4)` fix the initial
# state, the true model that executes the plan, the planner's R domains and the SPC noise.

# %%
setup = episode.setup(keys[0])
print("seed 1: initial qpos", np.round(np.asarray(setup.qpos0), 3))
for field, value in setup.theta_domains.items():
    print(f"  randomized {field}: planner domains {tuple(value.shape)}, true model "
          f"{tuple(setup.theta_true[field].shape)}")
# Push-T's geoms (floor, goal x2, stem, bar, pusher): sliding friction of the true model and
# of each domain (a contact uses the larger of its two geoms'; the goal geoms touch nothing)
true_mu = np.asarray(setup.theta_true["geom_friction"])[:, 0]
domain_mu = np.asarray(setup.theta_domains["geom_friction"])[:, :, 0]  # (R, ngeom)
print("  geom friction: true", np.round(true_mu, 3).tolist(),
      "| planner domains", np.round(domain_mu, 3).tolist())

# %% [markdown]
# ## 5. Metrics (on the executed trajectory, never on predictions)

# %%
task = episode.planner.task
period = cfg.episode.replan_period
for name, res in results.items():
    trials = rd.trial_metrics(res, task, period)
    cost = rd.mean_se([t["time_avg_cost"] for t in trials])
    err = rd.mean_se([t["final_position_error"] for t in trials])
    print(f"{name:5s}: time-averaged cost {cost[0]:.4f} ± {cost[1]:.4f}, "
          f"final position error {err[0]:.3f} ± {err[1]:.3f} m")

# %% [markdown]
# ## 6. Changing a float never recompiles
# Params are a pytree of arrays: a new sampling noise σ reuses the compiled episode.

# %%
params = episode.planner.default_params(risk_index=0)
params = params._replace(spc={**params.spc, "sigma": jnp.float32(0.2)})
t0 = time.perf_counter()
jax.block_until_ready(run(keys, params))
print(f"mean with sigma = 0.2: {time.perf_counter() - t0:.1f} s (no recompile)")

# %% [markdown]
# ## 7. Plot: position error over time (± SE over seeds), like Fig. 2b

# %%
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

args.out.mkdir(parents=True, exist_ok=True)
fig, ax = plt.subplots(figsize=(5, 3.2))
for name, res in results.items():
    err = np.asarray(res.records.errors["position"])  # (S, N replans): Push-T's error
    t = np.arange(err.shape[1]) * period
    m = err.mean(0)
    se = err.std(0, ddof=1) / np.sqrt(err.shape[0]) if err.shape[0] > 1 else 0 * m
    ax.plot(t, m, label=name)
    ax.fill_between(t, m - se, m + se, alpha=0.25)
ax.set(xlabel="time [s]", ylabel="block position error [m]", title=f"R = {args.domains}")
ax.legend()
fig.tight_layout()
fig.savefig(args.out / "position_error.png", dpi=120)
print(f"wrote {args.out / 'position_error.png'}")
