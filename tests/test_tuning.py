"""Live tuning of traced params (riskdr_core.tools.tuning): the tunables a plugin's config
declares, changes applied between replans without recompiling, the log and its replay.

Real physics at small sizes: the ``pivot`` task on the ``mujoco`` backend, K = 16, R = 2,
6 replans, starting from CVaR with α = 1 (the mean of the two domains), so that α = 0.5 (the
worse domain) changes every score.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskdr_core.errors import ConfigError
from riskdr_core.experiment.config import validate_run
from riskdr_core.experiment.runner import check_config, run_episode, simulate
from riskdr_core.spc.planner import plugin_params
from riskdr_core.tools.tuning import TUNING_FILE, Tuner, run_tuner

DATA = {"task": {"name": "pivot"}, "backend": {"name": "mujoco"},
        "planner": {"samples": 16}, "risk": {"name": "cvar", "config": {"alpha": 1.0}},
        "episode": {"domains": 2, "seconds": 0.12}, "seed": 1}
TUNED_AT = 2  # the replan the change of alpha is applied before


@pytest.fixture(scope="module")
def comps():
    return check_config(validate_run(DATA))


@pytest.fixture(scope="module")
def untuned(comps):
    result, *_ = simulate(comps.config, comps=comps)
    return np.asarray(result.records.best_score)[0]


@pytest.fixture(scope="module")
def tuned(comps, tmp_path_factory):
    """A run directory tuned live: alpha = 0.5 requested while replan 1 is prepared (as a
    GUI thread would), so it applies from replan 2 on; returns (out, tuner, counts), counts
    being the compile count seen before each replan."""
    out = tmp_path_factory.mktemp("tuned")
    tuner = run_tuner(comps, out=out)
    counts = []

    def on_replan(i, episode, carry, params, setup):
        counts.append(tuner.compiles)
        if i == TUNED_AT - 1:
            tuner.request("risk.alpha", 0.5)

    run_episode(comps.config, out, video=False, log=lambda _: None, comps=comps,
                on_replan=on_replan, **tuner.hooks())
    return out, tuner, counts


def test_a_plugin_whose_schema_fails_is_named_not_skipped_silently(comps, monkeypatch):
    """An algorithm whose config's JSON schema raises leaves its params out of live tuning,
    with one note naming it; the other plugins stay tunable."""
    from riskdr_core import registry

    real = registry.config_model

    class Broken:
        @staticmethod
        def model_json_schema():
            raise TypeError("cannot generate a schema for <class 'Custom'>\nsecond line")

    def config_model(group, name):
        return Broken if group == "spc" else real(group, name)

    monkeypatch.setattr(registry, "config_model", config_model)
    tuner = run_tuner(comps)
    paths = {t.path for t in tuner.tunables()}
    assert "risk.alpha" in paths and not any(p.startswith("spc.") for p in paths)
    assert tuner.notes == ("riskdr.spc plugin 'predictive_sampling': its params are not tunable "
                           "(reading its config's JSON schema failed: TypeError: cannot "
                           "generate a schema for <class 'Custom'>)",)
    monkeypatch.undo()
    assert run_tuner(comps).notes == ()


def test_tunables_come_from_the_plugins_configs(comps):
    tuner = run_tuner(comps)
    by_path = {t.path: t for t in tuner.tunables()}
    alpha = by_path["risk.alpha"]
    assert (alpha.plugin, alpha.value, alpha.low, alpha.high) == ("risk:cvar", 1.0, 0.0, 1.0)
    assert alpha.low_exclusive and not alpha.high_exclusive and alpha.allowed() == "(0, 1]"
    assert "tail fraction" in alpha.description
    assert "risk.sign" not in by_path  # cvar's tail choice, declared by no float field
    momentum = by_path["spc.tx.momentum"]
    assert (momentum.plugin, momentum.allowed()) == ("spc:predictive_sampling", "[0, 1)")
    assert by_path["spc.sigma"].value == 0.4  # float32 0.4, read back as 0.4
    assert by_path["task.w_p"].plugin == "task:pivot"
    assert {t.group for t in by_path.values()} == {"risk", "spc", "task"}
    assert [s.path for s in tuner.static] == ["planner.samples", "episode.domains",
                                              "planner.horizon"]
    assert all("recompiles" in s.description for s in tuner.static)


def test_a_change_applies_from_its_replan_on_without_recompiling(untuned, tuned):
    out, tuner, counts = tuned
    best = np.load(out / "trajectory.npz")["best_score"]
    np.testing.assert_array_equal(best[:TUNED_AT], untuned[:TUNED_AT])
    assert np.all(best[TUNED_AT:] != untuned[TUNED_AT:])
    assert counts == [0] + [1] * (len(best) - 1) and tuner.compiles == 1
    (change,) = tuner.changes
    assert {k: change[k] for k in ("replan", "path", "value", "previous")} == {
        "replan": TUNED_AT, "path": "risk.alpha", "value": 0.5, "previous": 1.0}
    assert change["time"] == pytest.approx(TUNED_AT * 0.02)
    lines = (out / TUNING_FILE).read_text().splitlines()
    assert [json.loads(line) for line in lines] == tuner.changes
    assert {t.path: t.value for t in tuner.tunables()}["risk.alpha"] == 0.5


def test_apply_keeps_the_params_pytree(comps):
    tuner = run_tuner(comps)
    params = plugin_params(comps.risks, comps.spc, comps.task)
    tuner.request("risk.alpha", 0.5)
    tuner.request("task.w_p", 3.0)
    new = tuner.apply(0, 0.0, params)
    assert jax.tree.structure(new) == jax.tree.structure(params)
    shapes = lambda p: jax.tree.map(lambda x: (x.shape, x.dtype, x.weak_type), p)  # noqa: E731
    assert shapes(new) == shapes(params)
    assert float(new.risk[0]["alpha"]) == 0.5 and float(new.task["w_p"]) == 3.0
    assert float(new.risk[0]["sign"]) == float(params.risk[0]["sign"])
    assert tuner.apply(1, 0.02, new) is new  # nothing pending: the same params


def test_the_compile_count_sees_a_retrace(comps):
    """The counter can fail: params whose dtype changes at replan 3 retrace the replan."""
    tuner = Tuner([])

    def hook(i, t, params):
        if i != 3:
            return params
        return params._replace(risk=(jax.tree.map(lambda x: x.astype(jnp.float16),
                                                  params.risk[0]),))

    simulate(comps.config, comps=comps, params_hook=hook, on_compile=tuner.count_compile)
    assert tuner.compiles == 2


@pytest.mark.slow
def test_the_jitted_replan_compiles_once_across_changes():
    """On a jittable backend the count is of the jitted replan period's traces: a change of
    α keeps it at 1, a change of a leaf's dtype retraces (mjx, tiny sizes)."""
    comps = check_config(validate_run({**DATA, "task": {"name": "pusht"},
                                       "backend": {"name": "mjx"},
                                       "planner": {"samples": 4, "horizon": 0.1},
                                       "episode": {"domains": 2, "seconds": 0.08}}))
    tuner = run_tuner(comps)
    counts = []

    def hook(i, t, params):
        params = tuner.apply(i, t, params)
        if i == 3:
            params = params._replace(task=jax.tree.map(lambda x: x.astype(jnp.float16),
                                                       params.task))
        return params

    def on_replan(i, *_):
        counts.append(tuner.compiles)
        if i == 0:
            tuner.request("risk.alpha", 0.5)

    simulate(comps.config, comps=comps, on_replan=on_replan, params_hook=hook,
             on_compile=tuner.count_compile)
    assert counts == [0, 1, 1, 1] and tuner.compiles == 2
    assert [c["replan"] for c in tuner.changes] == [1]


@pytest.mark.parametrize(("path", "value", "needs"), [
    ("risk.alpha", 0.0, "risk.alpha=0.0 is out of range: risk:cvar allows (0, 1]"),
    ("risk.alpha", 1.5, "risk.alpha=1.5 is out of range: risk:cvar allows (0, 1]"),
    ("risk.alpha", 1e-50, "float32 holds it as 0.0"),
    ("risk.alpha", float("nan"), "a finite float32 number is needed"),
    ("spc.tx.momentum", 1.0, "spc.tx.momentum=1.0 is out of range: spc:predictive_sampling "
                             "allows [0, 1)"),
    ("task.w_p", "2", "a number is needed"),
    ("risk.beta", 0.5, "unknown tunable 'risk.beta'; tunable paths: risk.alpha, spc.sigma"),
    ("planner.samples", 32, "planner.samples is static: changing it recompiles"),
])
def test_a_bad_request_is_one_line(comps, path, value, needs):
    tuner = run_tuner(comps)
    with pytest.raises(ConfigError) as exc:
        tuner.request(path, value)
    assert needs in str(exc.value) and "\n" not in str(exc.value)
    params = plugin_params(comps.risks, comps.spc, comps.task)
    assert tuner.apply(0, 0.0, params) is params and not tuner.changes  # nothing queued


def _config_file(tmp_path):
    path = tmp_path / "run.json"
    path.write_text(json.dumps(DATA))
    return path


def test_riskdr_run_tuning_reproduces_the_tuned_run(tuned, cli_main, tmp_path):
    out, tuner, _ = tuned
    again = tmp_path / "again"
    code, stdout, stderr = cli_main(["run", str(_config_file(tmp_path)), "--no-video",
                                     "--tuning", str(out / TUNING_FILE), "--out", str(again)])
    assert code == 0, stderr
    assert "tuning: 1 change from" in stdout and "compiled 1×" in stdout
    best = np.load(again / "trajectory.npz")["best_score"]
    np.testing.assert_array_equal(best, np.load(out / "trajectory.npz")["best_score"])
    replayed = [json.loads(line) for line in (again / TUNING_FILE).read_text().splitlines()]
    keys = ("replan", "path", "value", "previous")
    assert [{k: c[k] for k in keys} for c in replayed] == [{k: c[k] for k in keys}
                                                           for c in tuner.changes]


@pytest.mark.parametrize(("lines", "needs"), [
    (None, "no such file"),
    (['{"replan": 1, "path": "risk.alpha", "value": 0.5}', '{"replan": 2,'],
     "line 2: not JSON"),
    (['{"replan": 1, "path": "risk.beta", "value": 0.5}'], "line 1: unknown tunable 'risk.beta'"),
    (['', '{"replan": 1, "path": "risk.alpha", "value": 2}'],
     "line 2: risk.alpha=2 is out of range: risk:cvar allows (0, 1]"),
    (['{"replan": 6, "path": "risk.alpha", "value": 0.5}'],
     "line 1: replan 6 is outside this episode (replans 0 to 5)"),
    (['{"replan": "1", "path": "risk.alpha", "value": 0.5}'], "line 1: a record needs"),
])
def test_a_bad_tuning_file_exits_2_with_one_line(cli_main, tmp_path, lines, needs):
    log = tmp_path / "tuning.jsonl"
    if lines is not None:
        log.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    code, _, stderr = cli_main(["run", str(_config_file(tmp_path)), "--no-video",
                                "--tuning", str(log), "--out", str(out)])
    assert code == 2 and needs in stderr and "--tuning" in stderr
    assert len(stderr.strip().splitlines()) == 1 and not out.exists()


def test_riskdr_view_refuses_a_bad_tuning_file_before_writing(cli_main, tmp_path):
    log = tmp_path / "tuning.jsonl"
    log.write_text('{"replan": 1, "path": "risk.beta", "value": 0.5}\n')
    out = tmp_path / "out"
    code, _, stderr = cli_main(["view", str(_config_file(tmp_path)), "--tuning", str(log),
                                "--out", str(out), "--port", "0", "--no-hold"])
    assert code == 2 and "line 1: unknown tunable 'risk.beta'" in stderr
    assert len(stderr.strip().splitlines()) == 1 and not out.exists()
