"""One resolution step: ``resolve(RunConfig) -> ResolvedRun`` loads each plugin once and
derives the static specs; pydantic is the only validator of user input, with one set of
defaults; execution settings are their own config, out of a study's identity; plugin flags
come from the plugins' config schemas.
"""

from __future__ import annotations

from collections import Counter

import pytest

import riskdr_core as rd
from riskdr_core import registry
from riskdr_core.episode.config import EpisodeConfig
from riskdr_core.episode.core import EpisodeSpec
from riskdr_core.experiment import grid
from riskdr_core.experiment.build import build_episode
from riskdr_core.experiment.config import ExecutionConfig, RunConfig, validate_run
from riskdr_core.experiment.resolve import PluginCache, ResolvedRun, resolve
from riskdr_core.experiment.study_file import StudySpec, load_study
from riskdr_core.spc.config import PlannerConfig
from riskdr_core.spc.planner import PlannerSpec
from riskdr_core.study.owner import EXECUTION_ONLY, study_identity

SMALL = {"backend": {"name": "mujoco"}, "planner": {"samples": 4, "horizon": 0.1, "knots": 2},
         "episode": {"seconds": 0.04, "domains": 2}}


@pytest.fixture
def loads(monkeypatch):
    """Every ``registry.load`` call as ``(group, name, config)``."""
    seen: Counter = Counter()
    real = registry.load

    def spy(group, name, **config):
        seen[(group, name, tuple(sorted(config.items())))] += 1
        return real(group, name, **config)

    monkeypatch.setattr(registry, "load", spy)
    return seen


# ------------------------------------------------------------------------------ resolve
def test_resolve_then_build_loads_each_plugin_once(loads):
    cfg = validate_run(SMALL)
    run = resolve(cfg)
    assert isinstance(run, ResolvedRun)
    episode = build_episode(run)  # nothing loaded again
    assert episode.spec == run.episode_spec and episode.planner.spec == run.planner_spec
    groups = Counter(g for g, _, _ in loads)
    assert groups == {"tasks": 1, "samplers": 1, "risk": 1, "spc": 1, "backends": 1}, loads
    assert all(n == 1 for n in loads.values())
    # the task's rules sampler is core API: the `uniform` plugin is never named by core
    assert ("samplers", "uniform", ()) not in loads


def test_riskdr_run_path_resolves_once(loads):
    from riskdr_core.experiment.runner import check_config, run_episode

    cfg = validate_run(SMALL)
    run = run_episode(cfg, video=False, comps=check_config(cfg))
    assert run.result is not None
    assert all(n == 1 for n in loads.values()) and len(loads) == 5, loads


def test_a_grid_loads_each_distinct_plugin_once(loads):
    study = load_study({**SMALL, "study": {"seeds": 2, "grid": {
        "episode.domains": [0, 2, 4], "risk": ["mean", "max", "cvar:alpha=0.5"]}}})
    plan = grid.plan_study(study)
    assert len(plan.cells) == 9
    assert all(n == 1 for n in loads.values()), loads
    assert Counter(g for g, _, _ in loads)["risk"] == 3
    assert Counter(g for g, _, _ in loads)["tasks"] == 1


def test_a_cache_shares_plugins_and_checks_across_configs():
    cache = PluginCache()
    a = resolve(validate_run(SMALL), cache=cache)
    b = resolve(validate_run({**SMALL, "risk": {"name": "max"}}), cache=cache)
    assert a.task is b.task and a.spc is b.spc and a.risks != b.risks
    assert a.planner_model is not b.planner_model  # each resolved run owns its model


def test_resolve_names_the_plugin_field_of_a_bad_config():
    with pytest.raises(rd.ConfigError, match=r"^risk\.config: invalid config for "
                                             r"riskdr\.risk plugin 'cvar': alpha=1\.5"):
        resolve(validate_run({**SMALL, "risk": {"name": "cvar", "config": {"alpha": 1.5}}}))


# --------------------------------------------------------------- one set of defaults
def test_specs_take_their_defaults_from_the_models():
    p, e = PlannerConfig(), EpisodeConfig()
    assert PlannerSpec() == PlannerSpec.from_config(p)
    assert EpisodeSpec() == EpisodeSpec.from_config(e)
    assert RunConfig().planner == p and RunConfig().episode == e
    # a hand-made spec is checked by the same rules (one validator)
    with pytest.raises(ValueError, match="shorter than one planner step"):
        PlannerSpec(horizon=0.001).validate()
    with pytest.raises(ValueError, match="at least 2 knots"):
        PlannerSpec(num_knots=1, interpolation="linear").validate()
    with pytest.raises(ValueError, match="multiple of exec_dt"):
        EpisodeSpec(replan_period=0.0015).validate()
    PlannerSpec(num_samples=32, horizon=0.3).validate()


def test_a_config_only_plugin_table_keeps_the_default_name_everywhere():
    assert validate_run({"risk": {"config": {}}}).risk.name == "mean"
    study = load_study({"algorithm": {"config": {"sigma": 0.3}}, "study": {}})
    assert study.algorithm.name == "predictive_sampling"
    with pytest.raises(rd.ConfigError, match=r"needs sampler\.name beside sampler\.config"):
        load_study({"sampler": {"config": {}}, "study": {}})


# ------------------------------------------------------------------------ execution
def test_execution_config_is_the_study_tables_execution_keys():
    assert tuple(StudySpec.model_fields)[-len(ExecutionConfig.model_fields):] == tuple(
        ExecutionConfig.model_fields) == EXECUTION_ONLY
    study = load_study({"study": {"seed_batch": 2, "cells_per_call": 3, "devices": 1,
                                  "executor": "ray:workers=2,max_retries=1"}})
    ex = study.execution
    assert (ex.seed_batch, ex.cells_per_call, ex.devices) == (2, 3, 1)
    assert ex.executor.model_dump() == {"name": "ray", "config": {"workers": 2,
                                                                 "max_retries": 1}}
    # round trip; a bare executor name is written as before (study.json unchanged)
    assert load_study(study.file_dict()).execution == ex
    assert load_study({"study": {}}).file_dict()["study"]["executor"] == "local"


def test_execution_keys_are_not_the_studys_identity():
    base = {"study": {"seeds": 2, "grid": {"risk.name": ["mean", "max"]}}}
    other = {"study": {**base["study"], "seed_batch": 1, "cells_per_call": 2, "devices": 1,
                       "executor": {"name": "ray", "config": {"workers": 3}}}}
    assert study_identity(load_study(base)) == study_identity(load_study(other))
    a = grid.expand(load_study(base), check_plugins=False)
    b = grid.expand(load_study(other), check_plugins=False)
    assert [c.id for c in a] == [c.id for c in b]


def test_cell_hashes_of_existing_results_are_unchanged():
    """The cell hash of a 0.2 study's cell (the quick preset's R0-mean, as its study.json
    recorded it) is the same."""
    cfg = {"task": {"name": "pusht", "config": {}}, "sampler": None,
           "risk": {"name": "mean", "config": {}},
           "algorithm": {"name": "predictive_sampling", "config": {"sigma": 0.4}},
           "backend": {"name": "mujoco", "config": {}},
           "planner": {"samples": 32, "horizon": 0.5, "dt": 0.01, "knots": 6,
                       "interpolation": "zero", "iterations": 1, "risk_mode": "total",
                       "shard_rollouts": False},
           "episode": {"domains": 0, "seconds": 2.0, "exec_dt": 0.001,
                       "replan_period": 0.02}, "seed": 1}
    assert grid.config_hash(RunConfig.model_validate(cfg)) == "f8414d2398"


def test_the_cli_merges_executor_flags_into_the_execution_config():
    from riskdr_core.cli import study as cli_study
    from riskdr_core.cli.plugin_flags import declared_flags

    flags = {f.flag: f for f in declared_flags("executors")}
    assert {"--ray-address", "--workers", "--gpus-per-worker", "--cpus-per-worker",
            "--max-retries"} <= set(flags)
    assert flags["--ray-address"].field == "address" and flags["--workers"].owners == ("ray",)
    study = load_study({"study": {"seed_batch": 2, "executor": "ray:workers=2"}})
    ex = cli_study._execution(study, None, {flags["--max-retries"]: 1})
    assert ex.seed_batch == 2 and ex.executor.model_dump() == {
        "name": "ray", "config": {"workers": 2, "max_retries": 1}}
    ex = cli_study._execution(study, "local", {})  # another executor drops ray's options
    assert ex.executor.model_dump() == {"name": "local", "config": {}}
    with pytest.raises(rd.ConfigError, match="--workers: executor 'local' has no workers "
                                             r"option; executors that take it: ray"):
        cli_study._execution(study, "local", {flags["--workers"]: 2})


def test_risk_flags_come_from_the_risk_plugins_schemas():
    from riskdr_core.cli.plugin_flags import declared_flags

    flags = {f.flag: f for f in declared_flags("risk")}
    assert set(flags) == {"--alpha", "--tail"}
    assert set(flags["--alpha"].owners) == {"cvar", "var"}
    assert flags["--alpha"].description == registry.config_model(
        "risk", "cvar").model_fields["alpha"].description


def test_plugin_flag_commands_carry_evaluated_annotations():
    """A command wrapped with plugin flags has a ``__signature__`` whose annotations are
    objects, with their typer Option/Argument: typer < 0.29 reads a given signature as is,
    and with the strings of ``from __future__ import annotations`` it dropped every option's
    name (``--set`` became ``--overrides``, the study file an option)."""
    import inspect

    import typer

    from riskdr_core.cli import run, serve, study, view

    wrapped = [study.register, run.register, view.register, serve.register]
    app = typer.Typer()
    for register in wrapped:
        register(app)
    commands = [i.callback for i in app.registered_commands if hasattr(i.callback, "__wrapped__")]
    assert len(commands) == len(wrapped)
    for command in commands:
        for p in inspect.signature(command).parameters.values():
            assert not isinstance(p.annotation, str), (command.__name__, p.name)
    opts = {o for p in typer.main.get_command(app).commands["study"].params for o in p.opts}
    assert {"--set", "--reuse", "--workers"} <= opts and "--overrides" not in opts


def test_plugin_flags_are_read_from_source_without_importing_plugins():
    """The CLI's plugin flags come from the built-in plugins' config schemas, read from
    their source: the same flags, kinds and help as the imported models declare, and
    starting the CLI imports no plugin module."""
    import subprocess
    import sys

    from riskdr_core import registry
    from riskdr_core.cli import plugin_flags

    for group in plugin_flags.GROUPS:
        static = {f.flag: f for f in plugin_flags.declared_flags(group)}
        imported = {}
        for info in registry.available(group):
            if info.distribution != registry.BUILTIN_DIST:
                continue
            model = registry.load_plugin(group, info.name, check_extras=False).config
            for name, field in model.model_fields.items():
                extra = field.json_schema_extra
                if isinstance(extra, dict) and "cli" in extra:
                    imported.setdefault(extra["cli"], set()).add((info.name, name))
        assert set(static) == set(imported), group
        for flag, f in static.items():
            assert {(o, f.field) for o in f.owners} == imported[flag], flag
    assert {f.flag for f in plugin_flags.declared_flags("executors")} >= {
        "--ray-address", "--workers", "--gpus-per-worker", "--cpus-per-worker",
        "--max-retries"}
    code = ("import sys, riskdr_core.cli.main\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('riskdr_risk', 'riskdr_spc',"
            " 'riskdr_evosax', 'riskdr_ray', 'optax', 'evosax', 'ray')]\nprint(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]", out.stdout
