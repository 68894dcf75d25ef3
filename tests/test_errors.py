"""Every bad input gets a one-line error naming the field or plugin, exit status 2, no traceback.

These run the real CLI; each fails during validation, before any physics is compiled.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
import textwrap

import pytest
from typer.testing import CliRunner

from riskdr_core.cli.main import app


def _cli(args, tmp_path):
    """Invoke ``riskdr`` in-process; returns (exit code, combined output)."""
    res = CliRunner().invoke(app, args, catch_exceptions=True)
    # main() maps RiskdrError to exit 2; CliRunner bypasses main(), so do the same here
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        from riskdr_core.errors import RiskdrError

        assert isinstance(res.exception, RiskdrError), repr(res.exception)
        return 2, str(res.exception)
    return res.exit_code, res.output


RUN_CASES = [
    (["--samples", "0"], "planner.samples=0"),
    (["--domains", "-1"], "episode.domains=-1"),
    (["--risk", "cvar", "--alpha", "0"], "alpha=0.0"),
    (["--risk", "cvar", "--alpha", "1.5"], "alpha=1.5"),
    (["--risk", "var", "--tail", "middle"], "tail='middle'"),
    (["--sigma", "-0.1"], "sigma=-0.1"),
    (["--algorithm", "mppi", "--set", "algorithm.config.temperature=-1"], "temperature=-1"),
    (["--set", "planner.horizon=0.001"], "shorter than one planner step"),
    (["--set", "planner.knots=0"], "planner.knots=0"),
    (["--set", "planner.knots=1", "--set", "planner.interpolation=linear"], "at least 2 knots"),
    (["--seed", "0"], "seed=0"),
    (["--set", "episode.seconds=nan"], "finite"),
    (["--set", "episode.secnds=2"], "episode.secnds: unknown key"),
    (["--set", "planner.samples=many"], "planner.samples='many'"),
    (["--risk", "maxx"], "did you mean 'max'"),
    (["--task", "pushtt"], "did you mean 'pusht'"),
    (["--algorithm", "ppi"], "no spc plugin named 'ppi'"),
    (["--backend", "warpp"], "no backends plugin named 'warpp'"),
    (["--set", "risk.config.alhpa=0.1", "--risk", "cvar"], "alhpa: unknown key"),
    (["--set", "episode.replan_period=0.0015"], "multiple of exec_dt"),
]


@pytest.mark.parametrize(("args", "expected"), RUN_CASES, ids=[c[1] for c in RUN_CASES])
def test_run_rejects_bad_input(args, expected, tmp_path):
    code, out = _cli(["run", *args, "--seconds", "0.1", "--out", str(tmp_path / "o")]
                     if "--seconds" not in args else ["run", *args], tmp_path)
    assert code == 2, out
    assert expected in out
    assert "Traceback" not in out
    assert not (tmp_path / "o").exists()  # nothing written for a config that never ran


@pytest.mark.parametrize(("name", "text", "expected"), [
    ("bad.toml", "[planner\nsamples = 3\n", "is malformed"),
    ("bad.yaml", "planner: [1, 2\n", "is malformed"),
    ("list.yaml", "- 1\n- 2\n", "mapping at top level"),
    ("conf.ini", "[a]\n", "unknown format"),
    ("typo.toml", "[planer]\nsamples = 3\n", "planer: unknown key"),
    ("type.toml", "[episode]\ndomains = 'four'\n", "episode.domains='four'"),
])
def test_run_rejects_bad_config_files(name, text, expected, tmp_path):
    path = tmp_path / name
    path.write_text(text)
    code, out = _cli(["run", str(path), "--out", str(tmp_path / "o")], tmp_path)
    assert code == 2 and expected in out, out


def test_missing_config_file(tmp_path):
    code, out = _cli(["run", str(tmp_path / "nope.toml")], tmp_path)
    assert code == 2 and "does not exist" in out


def test_results_path_that_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    code, out = _cli(["run", "--seconds", "0.1", "--out", str(f)], tmp_path)
    assert code == 2 and "is a file" in out


def test_console_script_exit_status_and_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "riskdr_core.cli.main", "run", "--samples",
                           "-3", "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "planner.samples=-3" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


# ----------------------------------------------------------------- broken task plugins
BROKEN_TASKS = """
    import jax.numpy as jnp, mujoco
    from riskdr_core import Task, plugin

    NO_LIMITS = '''<mujoco><worldbody><body><joint name="j" type="slide"/>
      <geom size="0.1" mass="1"/></body></worldbody>
      <actuator><motor joint="j" ctrllimited="false"/></actuator></mujoco>'''

    def _task(name, make_model):
        zero = lambda *a: jnp.zeros(())
        return Task(name=name, make_model=make_model, running_cost=zero, terminal_cost=zero,
                    initial_state=lambda k: (jnp.zeros(1), jnp.zeros(1)),
                    errors=lambda q, v: {"position": jnp.zeros(()), "orientation": jnp.zeros(())},
                    goal_reached=lambda e: jnp.zeros((), bool), default_sampler="uniform")

    def _bad_xml(dt):
        return mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom type='nope'/></mujoco>")

    def _no_limits(dt):
        return mujoco.MjModel.from_xml_string(NO_LIMITS)

    @plugin(summary="XML fails to load")
    def bad_xml(config):
        return _task("bad_xml", _bad_xml)

    @plugin(summary="controls without limits")
    def no_limits(config):
        return _task("no_limits", _no_limits)
    """


@pytest.fixture
def broken_tasks(tmp_path, monkeypatch):
    info = tmp_path / "broken_tasks-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-tasks\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        "[riskdr.tasks]\nbad_xml = broken_tasks_mod:bad_xml\n"
        "no_limits = broken_tasks_mod:no_limits\n")
    (tmp_path / "broken_tasks_mod.py").write_text(textwrap.dedent(BROKEN_TASKS))
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    yield
    sys.modules.pop("broken_tasks_mod", None)


def test_task_whose_xml_fails(broken_tasks, tmp_path):
    code, out = _cli(["run", "--task", "bad_xml", "--out", str(tmp_path / "o")], tmp_path)
    assert code == 2 and "failed to build its MuJoCo model" in out and "bad_xml" in out


def test_task_without_control_limits(broken_tasks, tmp_path):
    code, out = _cli(["run", "--task", "no_limits", "--out", str(tmp_path / "o")], tmp_path)
    assert code == 2 and "no control limits" in out
