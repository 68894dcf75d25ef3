"""``planner.shard_rollouts``: one replan's ``K·R`` rollouts split over local devices.

The device test runs in a subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
(XLA reads it when JAX starts its backends, so never in this process): one MJX Push-T replan,
``K = 7`` tapes (padded to 8 over 2 devices) × ``R = 2`` domains, ``vmap``-ed over two
start states, sharded vs not. The physics must really run on 4 tapes per device, the costs
come back replicated over both devices, and every output agrees with one device (measured:
bit-identical on this CPU; asserted to float round-off).
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from riskdr_core.spc.sharding import padded_size

CHILD = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_compilation_cache_dir", sys.argv[1] or None)
from riskdr_core.experiment import build
from riskdr_core.experiment.resolve import resolve
from riskdr_core.experiment.config import validate_run
from riskdr_core.spc.sharding import replicate, rollout_mesh
assert len(jax.local_devices()) == 2, jax.local_devices()
K, R = 7, 2
out = {}
for shard in (False, True):
    cfg = validate_run({"backend": {"name": "mjx"}, "episode": {"domains": R},
                        "planner": {"samples": K, "horizon": 0.2, "shard_rollouts": shard}})
    comps = resolve(cfg)
    planner, mj = build.build_planner(cfg, (build.load_risk(cfg.risk),), comps)
    params = planner.default_params()
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    starts = [comps.task.initial_state(k) for k in jax.random.split(jax.random.PRNGKey(4), 2)]
    qpos = jnp.stack([s[0] for s in starts]); qvel = jnp.stack([s[1] for s in starts])
    theta = comps.sampler.sample(jax.random.PRNGKey(5), mj, R)
    models = planner.rollout.prepare(theta)
    state = planner.init(params)
    mesh = rollout_mesh(planner.rollout)
    state, models = replicate((state, models), mesh)  # committed to device 0 otherwise
    step = jax.vmap(planner.step, in_axes=(None, None, None, 0, 0, 0))
    traced = jax.jit(step).trace(state, params, models, qpos, qvel, keys)
    if shard:  # the shard_map of the rollout: its body sees 4 of the 8 padded tapes
        def find(jx):
            for e in jx.eqns:
                if e.primitive.name == "shard_map":
                    return e
                for p in e.params.values():
                    sub = getattr(p, "jaxpr", p)
                    if hasattr(sub, "eqns") and (f := find(sub)) is not None:
                        return f
        eqn = find(traced.jaxpr.jaxpr)
        out["mesh"] = int(mesh.size)
        out["body_shapes"] = [list(v.aval.shape) for v in eqn.params["jaxpr"].invars]
    new, info = traced.lower().compile()(state, params, models, qpos, qvel, keys)
    out[str(shard)] = {"costs": np.asarray(info.costs).tolist(),
                       "scores": np.asarray(info.scores).tolist(),
                       "weights": np.asarray(info.weights).tolist(),
                       "mean": np.asarray(new.mean).tolist(),
                       "devices": len(info.costs.sharding.device_set),
                       "replicated": bool(info.costs.sharding.is_fully_replicated)}
print("RESULT" + json.dumps(out))
"""


@pytest.mark.slow
def test_sharded_replan_agrees_with_one_device(two_host_devices):
    out = two_host_devices(CHILD, timeout=600)
    one, two = out["False"], out["True"]
    assert out["mesh"] == 2
    # the body's controls argument: (4 tapes per device, H = 20, nu = 2), vmap's seed axis
    # added unsharded in front
    assert [2, 4, 20, 2] in out["body_shapes"], out["body_shapes"]
    assert one["devices"] == 1
    assert two["devices"] == 2 and two["replicated"]
    costs = np.asarray(one["costs"])
    assert costs.shape == (2, 7, 2) and np.isfinite(costs).all()
    assert np.ptp(costs[0]) > 0  # the tapes differ: the comparison is not trivial
    for k in ("costs", "scores", "weights", "mean"):
        np.testing.assert_allclose(two[k], one[k], rtol=1e-5, atol=1e-6, err_msg=k)


WARP_CHILD = r"""
import json, sys
import jax, numpy as np
jax.config.update("jax_compilation_cache_dir", sys.argv[1] or None)
from riskdr_core.experiment import build
from riskdr_core.experiment.resolve import resolve
from riskdr_core.experiment.config import validate_run
from riskdr_core.spc.sharding import replicate, rollout_mesh
K, R = 5, 2
out = {}
for shard in (False, True):
    cfg = validate_run({"backend": {"name": "warp"}, "episode": {"domains": R},
                        "planner": {"samples": K, "horizon": 0.05, "shard_rollouts": shard}})
    comps = resolve(cfg)
    planner, mj = build.build_planner(cfg, (build.load_risk(cfg.risk),), comps)
    params = planner.default_params()
    qpos, qvel = comps.task.initial_state(jax.random.PRNGKey(4))
    models = planner.rollout.prepare(comps.sampler.sample(jax.random.PRNGKey(5), mj, R))
    state, models, qpos, qvel = replicate((planner.init(params), models, qpos, qvel),
                                          rollout_mesh(planner.rollout))
    step = jax.vmap(planner.step, in_axes=(None, None, None, None, None, 0))
    _, info = jax.jit(step)(state, params, models, qpos, qvel,
                            jax.random.split(jax.random.PRNGKey(3), 2))
    engine = planner.rollout.handle
    out[str(shard)] = {"costs": np.asarray(info.costs).tolist(),
                       "worlds": sorted({w for _, w, _ in engine._cache})}
print("RESULT" + json.dumps(out))
"""


@pytest.mark.slow
def test_sharded_warp_replan_agrees_with_one_device(two_host_devices):
    """Warp's FFI call runs once per device on that device's worlds (CPU kernels here)."""
    pytest.importorskip("mujoco_warp")
    out = two_host_devices(WARP_CHILD)
    # 2 seeds x 5 tapes x 2 domains = 20 worlds in one call; sharded: 2 x 3 x 2 = 12 per
    # device (5 tapes padded to 6)
    assert out["False"]["worlds"] == [20] and out["True"]["worlds"] == [12]
    np.testing.assert_allclose(out["True"]["costs"], out["False"]["costs"], rtol=1e-5,
                               atol=1e-6)


@given(st.integers(1, 4096), st.integers(1, 64))
def test_padded_size_is_the_next_multiple(k, d):
    p = padded_size(k, d)
    assert p % d == 0 and k <= p < k + d


def test_host_backend_is_refused_in_one_line(cli_main):
    code, _, err = cli_main(["run", "--backend", "mujoco", "--set",
                             "planner.shard_rollouts=true", "--seconds", "0.02", "--no-video",
                             "--out", os.devnull + "-never-written"])
    assert code == 2
    line = err.strip()
    assert "\n" not in line and "planner.shard_rollouts" in line and "'mujoco'" in line


def test_bench_refuses_a_host_backend(cli_main):
    code, _, err = cli_main(["bench", "--shard-rollouts", "--backend", "mujoco", "-R", "1"])
    assert code == 2
    assert "--shard-rollouts" in err and "'mujoco'" in err and "\n" not in err.strip()


def test_one_device_mesh_leaves_the_rollout_alone():
    from riskdr_core.spc.rollout import Rollout
    from riskdr_core.spc.sharding import rollout_mesh, shard_rollout, tape_mesh

    ro = Rollout(model=None, prepare=lambda t: t, in_axes=None, run=lambda *a: a)
    assert shard_rollout(ro, tape_mesh(1)) is ro and rollout_mesh(ro) is None
    host = Rollout(model=None, prepare=lambda t: t, in_axes=None, run=lambda *a: a,
                   jittable=False)
    with pytest.raises(ValueError, match="host"):
        shard_rollout(host, tape_mesh(1))


def test_study_refuses_a_host_backend_before_running(tmp_path):
    from riskdr_core.errors import ConfigError
    from riskdr_core.study import run_study

    study = {"backend": {"name": "mujoco"}, "planner": {"shard_rollouts": True},
             "study": {"seeds": 1}}
    with pytest.raises(ConfigError, match=r"planner\.shard_rollouts.*'mujoco'"):
        run_study(study, tmp_path / "out", log=lambda m: None, figures=False)
    assert not (tmp_path / "out").exists()


def test_cell_ids_ignore_the_option_at_its_default():
    """Results computed before the option existed keep their cell ids."""
    import hashlib

    from riskdr_core.experiment.config import validate_run
    from riskdr_core.experiment.grid import HASH_NEUTRAL, config_hash

    cfg = validate_run({"backend": {"name": "mjx"}})
    d = cfg.model_dump(mode="json")
    d.pop("seed")
    del d["planner"]["shard_rollouts"]  # a config as the code before the option dumped it
    for path in HASH_NEUTRAL:  # and before the other options added since 0.2.0
        table = d
        for part in path[:-1]:
            table = table[part]
        table.pop(path[-1], None)
    before = hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode())
    assert config_hash(cfg) == before.hexdigest()[:10]
    sharded = validate_run({"backend": {"name": "mjx"}, "planner": {"shard_rollouts": True}})
    assert config_hash(sharded) != config_hash(cfg)
