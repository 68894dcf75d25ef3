"""The ``mjcf`` task's files: model paths relative to the run or study file (any plugin's
path fields, :func:`riskdr_core.path_field`), the model file's provenance recorded by a
study (an edited model refused on resume) and the true model's own randomization rules."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest
from mjcf_examples import EXAMPLES

import riskdr_core as rd
from riskdr_core import PluginConfig, path_field
from riskdr_core.experiment import paths
from riskdr_core.experiment.build import build_episode
from riskdr_core.experiment.config import validate_run
from riskdr_core.experiment.grid import config_hash, expand, load_preset, load_study
from riskdr_core.experiment.runner import load_config
from riskdr_core.plugin import path_fields

TINY = """<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="ball" pos="0 0 0.1"><freejoint name="free"/><geom name="ball" size="0.05"/>
      <site name="tip"/></body>
    <body name="arm"><joint name="hinge" axis="0 0 1" range="-1 1"/>
      <geom name="arm" size="0.02" fromto="0 0 0 0.1 0 0" type="capsule"/></body>
  </worldbody>
  <actuator><motor name="m" joint="hinge" ctrlrange="-1 1"/></actuator>
</mujoco>
"""

RUN = """
[task]
name = "mjcf"
[task.config]
model = "tiny.xml"
[[task.config.cost]]
kind = "position"
site = "tip"
target = [0, 0, 0.1]
error = { name = "height", goal = 0.01 }
[backend]
name = "mujoco"
[planner]
samples = 4
horizon = 0.02
dt = 0.01
knots = 2
[episode]
domains = 1
seconds = 0.02
exec_dt = 0.01
replan_period = 0.02
"""


@pytest.fixture
def files(tmp_path, monkeypatch):
    """A model and a run file in ``tmp_path/robot``; the test runs in ``tmp_path/else``."""
    robot, elsewhere = tmp_path / "robot", tmp_path / "else"
    robot.mkdir()
    elsewhere.mkdir()
    (robot / "tiny.xml").write_text(TINY)
    (robot / "run.toml").write_text(RUN)
    monkeypatch.chdir(elsewhere)
    return robot, elsewhere


# ------------------------------------------------------------------------- paths
def test_a_run_files_model_path_is_relative_to_its_folder(files):
    robot, _ = files
    cfg = load_config(str(robot / "run.toml"), [], {})
    assert cfg.task.config["model"] == str(robot / "tiny.xml")
    task = rd.load("tasks", "mjcf", **cfg.task.config)
    assert task.provenance["model"] == str(robot / "tiny.xml")


def test_a_command_line_model_path_is_relative_to_the_current_directory(files):
    robot, elsewhere = files
    (elsewhere / "other.xml").write_text(TINY)
    cfg = load_config(str(robot / "run.toml"), ["task.config.model=other.xml"], {})
    assert cfg.task.config["model"] == str(elsewhere / "other.xml")
    absolute = str(robot / "tiny.xml")  # an absolute path stays as written
    cfg = load_config(None, ["task=mjcf", f"task.config.model={absolute}"], {})
    assert cfg.task.config["model"] == absolute


def test_a_study_files_paths_and_grid_values_are_relative_to_its_folder(files):
    robot, elsewhere = files
    (robot / "study.toml").write_text(RUN + '[study.grid]\n"task.config.model" = '
                                            '["tiny.xml", "sub/b.xml"]\n')
    study = load_study(robot / "study.toml", ["study.grid.task.config.terminal_weight=[1.0]"])
    assert study.task.config["model"] == str(robot / "tiny.xml")
    assert study.study.grid["task.config.model"] == [str(robot / "tiny.xml"),
                                                      str(robot / "sub" / "b.xml")]
    cells = expand(study, check_plugins=False)
    assert [c.config.task.config["model"] for c in cells] == study.study.grid[
        "task.config.model"]
    # a grid axis given on the command line: against the current directory
    study = load_study(robot / "study.toml", ["study.grid.task.config.model=[c.xml]"])
    assert study.study.grid["task.config.model"] == [str(elsewhere / "c.xml")]
    # whole plugin specs of a grid axis, in the file
    (robot / "s2.toml").write_text(RUN + '[study.grid]\ntask = ["mjcf:model=tiny.xml", '
                                         '"pusht"]\n')
    axis = load_study(robot / "s2.toml").study.grid["task"]
    assert axis[0] == {"name": "mjcf", "config": {"model": str(robot / "tiny.xml")}}
    assert axis[1] == "pusht"  # no path field: as written


def test_the_examples_run_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for example, model in (("mjcf_ledge", "ledge.xml"), ("mjcf_pivot", "pivot.xml")):
        study = load_study(EXAMPLES / example / "study.toml")
        assert study.task.config["model"] == str(EXAMPLES / example / model)
        cfg = load_config(str(EXAMPLES / example / "run.toml"), [], {})
        assert cfg.task.config["model"] == str(EXAMPLES / example / model)


def test_configs_without_path_fields_are_unchanged(tmp_path, monkeypatch):
    """A preset (no plugin declares a path field there) loads to the same config and cell
    hashes from any directory, byte for byte as its file says."""
    monkeypatch.chdir(tmp_path)
    here = [c.hash for c in expand(load_preset("quick"), check_plugins=False)]
    data = json.loads(json.dumps(load_preset("quick").file_dict()))
    assert paths.resolve_paths(data, tmp_path) == data
    monkeypatch.chdir(Path(__file__).parent)
    assert [c.hash for c in expand(load_preset("quick"), check_plugins=False)] == here
    cfg = validate_run({"task": {"name": "pusht", "config": {}}})
    assert config_hash(cfg) == config_hash(validate_run({}))


def test_any_plugin_declares_its_path_fields(tmp_path, monkeypatch):
    """A plugin of one's own marks its path fields with ``path_field`` (also in a nested
    config model) and gets the same resolution; other strings stay as written."""

    class Inner(PluginConfig):
        table: str = path_field("t.csv")

    class Config(PluginConfig):
        data: tuple[str, ...] = path_field(())
        label: str = "x.csv"
        inner: Inner = Inner()

    assert path_fields(Config) == {"data": None, "inner": Inner}
    real = rd.registry.config_model
    monkeypatch.setattr(rd.registry, "config_model", lambda group, name: (
        Config if (group, name) == ("tasks", "mine") else real(group, name)))
    data = {"task": {"name": "mine", "config": {"data": ["a.csv", "/abs/b.csv"],
                                                "label": "x.csv",
                                                "inner": {"table": "t/u.csv"}}}}
    out = paths.resolve_paths(data, tmp_path)["task"]["config"]
    assert out == {"data": [str(tmp_path / "a.csv"), "/abs/b.csv"], "label": "x.csv",
                   "inner": {"table": str(tmp_path / "t" / "u.csv")}}


# ------------------------------------------------------------------------- provenance
@pytest.mark.slow
def test_a_study_records_the_model_hash_and_refuses_an_edited_model(files, cli_main):
    """study.json and the report hold the model file's sha256; after the file changed, the
    resume is refused in one line (exit 2) and nothing is lost; restored, it resumes."""
    robot, elsewhere = files
    (robot / "study.toml").write_text(RUN + "[study]\nseeds = 1\n")
    out = elsewhere / "results"
    argv = ["study", str(robot / "study.toml"), "--out", str(out), "--no-progress",
            "--no-figures"]
    code, _, err = cli_main(argv)
    assert code == 0, err
    model = robot / "tiny.xml"
    sha = rd.load("tasks", "mjcf", model=str(model), cost=[{
        "kind": "position", "site": "tip", "target": [0, 0, 0.1],
        "error": {"name": "height", "goal": 0.01}}]).provenance["model_sha256"]
    import hashlib

    assert sha == hashlib.sha256(model.read_bytes()).hexdigest()
    record = json.loads((out / "study.json").read_text())
    assert [c["provenance"] for c in record["cells"]] == [{"model": str(model),
                                                           "model_sha256": sha}]
    assert sha in (out / "report.html").read_text()
    cells = sorted((out / "cells").iterdir())

    model.write_text(TINY.replace('size="0.05"', 'size="0.06"'))  # the file changed
    code, _, err = cli_main(argv)
    assert code == 2
    line = err.strip()
    assert "\n" not in line and "Traceback" not in err
    assert "model_sha256" in line and sha in line and "--force" in line
    assert sorted((out / "cells").iterdir()) == cells  # nothing lost
    assert json.loads((out / "study.json").read_text()) == record

    model.write_text(TINY)  # restored: the finished cell is resumed, not recomputed
    code, stdout, err = cli_main(argv)
    assert code == 0, err
    assert "0 cell(s) computed" in stdout and "1 already finished" in stdout


def test_a_run_directory_records_the_model_hash(files):
    robot, elsewhere = files
    from riskdr_core.experiment.runner import run_episode

    cfg = load_config(str(robot / "run.toml"), [], {})
    run_episode(cfg, elsewhere / "run", video=False, log=lambda _: None)
    record = json.loads((elsewhere / "run" / "config.json").read_text())
    assert record["provenance"]["model"] == str(robot / "tiny.xml")
    assert len(record["provenance"]["model_sha256"]) == 64


# ------------------------------------------------------------------------- true model
def _episode(files, sampler, domains=4):
    robot, _ = files
    cfg = load_config(str(robot / "run.toml"), [f"episode.domains={domains}"], {})
    return build_episode(validate_run({**cfg.model_dump(mode="json"), "sampler": sampler}))


FRICTION = {"field": "geom_friction", "rows": ["ball"], "cols": [0], "low": 0.5,
            "high": 1.0}
TRUE_FRICTION = {**FRICTION, "low": 2.0, "high": 3.0}


@pytest.mark.parametrize("sampler", ["uniform", "mjcf"])
def test_the_true_model_follows_its_own_rules(files, sampler):
    """With ``true_rules`` each seed's true model (the model the episode executes on) draws
    its parameters from them, the planner's domains from ``rules``; it is never one of the
    domains."""
    ep = _episode(files, {"name": sampler, "config": {"rules": [FRICTION],
                                                       "true_rules": [TRUE_FRICTION]}})
    ball = 1  # geom id of "ball"
    seen = []
    for seed in range(1, 6):
        setup = ep.setup(jax.random.PRNGKey(seed))
        true = float(np.asarray(setup.theta_true["geom_friction"])[ball, 0])
        doms = np.asarray(setup.theta_domains["geom_friction"])[:, ball, 0]
        assert 2.0 <= true <= 3.0 and np.all((doms >= 0.5) & (doms <= 1.0))
        np.testing.assert_allclose(ep.true_model(setup).geom_friction[ball, 0], true,
                                   rtol=1e-6)
        seen.append(true)
    assert len(set(seen)) == len(seen)  # drawn per seed
    assert "true model per seed: its own rules" in ep.sampler.describe()


def test_without_true_rules_the_true_model_is_drawn_apart_from_the_domains(files):
    ep = _episode(files, {"name": "uniform", "config": {"rules": [FRICTION]}})
    for seed in range(1, 6):
        setup = ep.setup(jax.random.PRNGKey(seed))
        true = float(np.asarray(setup.theta_true["geom_friction"])[1, 0])
        doms = np.asarray(setup.theta_domains["geom_friction"])[:, 1, 0]
        assert 0.5 <= true <= 1.0 and not np.any(np.isclose(doms, true, rtol=0, atol=1e-7))


def test_empty_true_rules_execute_on_the_nominal_model(files):
    ep = _episode(files, {"name": "uniform", "config": {"rules": [FRICTION],
                                                         "true_rules": []}})
    setup = ep.setup(jax.random.PRNGKey(3))
    assert dict(setup.theta_true) == {}
    nominal = ep.exec_model.geom_friction[1, 0]
    assert ep.true_model(setup).geom_friction[1, 0] == nominal == 1.0


def test_a_bad_true_rule_is_refused_when_the_config_is_resolved(files):
    """Before any output: one line naming ``true_rules[i]`` and the model's names."""
    from riskdr_core.experiment.resolve import resolve

    robot, _ = files
    cfg = load_config(str(robot / "run.toml"), [], {})
    bad = {"name": "uniform", "config": {"rules": [FRICTION],
                                         "true_rules": [{**TRUE_FRICTION, "rows": ["bal"]}]}}
    with pytest.raises(rd.ConfigError) as info:
        resolve(validate_run({**cfg.model_dump(mode="json"), "sampler": bad}))
    msg = str(info.value)
    assert "true_rules[0].rows: no geom named 'bal'" in msg and "\n" not in msg
