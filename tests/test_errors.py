"""Bad input that needs a real console script or broken task plugins: exit status 2, one line.

The bulk of the bad-input cases is tests/test_bad_input.py; these run the real CLI too.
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


# The run / config-file / study bad-input cases live in tests/test_bad_input.py.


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
    from riskdr_core import ErrorSpec, Task, plugin

    NO_LIMITS = '''<mujoco><worldbody><body><joint name="j" type="slide"/>
      <geom size="0.1" mass="1"/></body></worldbody>
      <actuator><motor joint="j" ctrllimited="false"/></actuator></mujoco>'''

    def _task(name, make_model):
        zero = lambda *a: jnp.zeros(())
        return Task(name=name, make_model=make_model, running_cost=zero, terminal_cost=zero,
                    initial_state=lambda k: (jnp.zeros(1), jnp.zeros(1)),
                    errors=lambda q, v: {"position": jnp.zeros(()), "orientation": jnp.zeros(())},
                    goal_reached=lambda e: jnp.zeros((), bool), default_sampler="uniform",
                    error_specs=(ErrorSpec("position"), ErrorSpec("orientation")))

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


def test_out_of_memory_is_one_line_with_what_to_lower(tmp_path, monkeypatch, capsys, cli_main):
    """A real XLA allocation failure inside `riskdr study` (4 TiB on the CPU): one line
    naming it and what to lower, exit status 1; any other RuntimeError keeps its traceback."""
    import jax
    import jax.numpy as jnp

    import riskdr_core.study as study_pkg
    from riskdr_core.experiment.memory import out_of_memory

    def too_big(*_a, **_k):
        jax.jit(lambda: jnp.ones((1 << 40,), jnp.float32))().block_until_ready()

    monkeypatch.setattr(study_pkg, "run_study", too_big)
    spec = tmp_path / "s.toml"
    spec.write_text("[study]\nseeds = 1\n")
    code, _, err = cli_main(["study", str(spec), "--out", str(tmp_path / "res")], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert "out of memory (RESOURCE_EXHAUSTED" in err and "study.cells_per_call=1" in err

    def bug(*_a, **_k):
        raise RuntimeError("an internal error")

    monkeypatch.setattr(study_pkg, "run_study", bug)
    with pytest.raises(RuntimeError, match="an internal error"):
        cli_main(["study", str(spec), "--out", str(tmp_path / "res")], capsys)
    # MuJoCo Warp's allocation failure inside JAX's FFI call, as a study on an H200 raised it
    msg = ("UNKNOWN: FFI callback error: RuntimeError: Failed to allocate 150732800 bytes on "
           "device 'cuda:0' [executable_name='jit_run_cells']")
    assert out_of_memory(RuntimeError(msg)).startswith("Failed to allocate 150732800 bytes")
    assert out_of_memory(ValueError("out of memory")) is None
