"""``riskdr bench``: a tiny benchmark through the CLI prints valid JSON lines (no timings
are asserted)."""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from riskdr_core.cli.main import app

KEYS = {"backend", "samples", "domains", "replan_ms_median", "replan_ms_p10",
        "replan_ms_p90", "compile_s", "steps_per_s", "floor_ms_median", "floor_ratio",
        "device"}


def _lines(output: str) -> list[dict]:
    return [json.loads(line) for line in output.splitlines() if line.startswith("{")]


@pytest.mark.parametrize(("backend", "domains"), [
    ("mujoco", (1, 2)), pytest.param("mjx", (1,), marks=pytest.mark.slow)])
def test_bench_json_lines(backend, domains):
    flags = [x for r in domains for x in ("--domains", str(r))]
    result = CliRunner().invoke(app, [
        "bench", "--json", "--backend", backend, "--samples", "4", *flags, "--repeats", "2",
        "--horizon", "0.05"])
    assert result.exit_code == 0, result.output
    rows = _lines(result.stdout)
    assert len(rows) == len(domains)
    assert len(result.stdout.strip().splitlines()) == len(domains)  # stdout: JSON only
    for row, R in zip(rows, domains, strict=True):
        assert set(row) >= KEYS
        assert row["backend"] == backend
        assert row["samples"] == 4 and row["domains"] == R
        assert row["horizon_steps"] == 5
        for k in KEYS - {"backend", "samples", "domains", "device"}:
            assert isinstance(row[k], float) and math.isfinite(row[k]) and row[k] > 0, k
        assert row["replan_ms_p10"] <= row["replan_ms_median"] <= row["replan_ms_p90"]
        assert isinstance(row["device"], str) and row["device"]
        for k in ("jax_peak_mb", "warp_peak_mb"):  # None on CPU; a size where measured
            assert row[k] is None or (isinstance(row[k], float) and row[k] > 0), k


def test_bench_table_and_persistent_cache(tmp_path):
    cache = tmp_path / "jax-cache"
    result = CliRunner().invoke(app, [
        "bench", "--backend", "mujoco", "-K", "4", "-R", "0", "--repeats", "1",
        "--horizon", "0.03", "--nthread", "1", "--persistent-cache", str(cache),
        "--in-process"])
    assert result.exit_code == 0, result.output
    assert "physics floor" in result.stdout and "mujoco" in result.stdout
    assert cache.is_dir()


def test_bench_library_call():
    from riskdr_core.tools import bench
    rows = list(bench.run_bench(["mujoco"], samples=4, domains=[1], repeats=1, horizon=0.02,
                                backend_configs={"mujoco": {"nthread": 0}}))
    assert len(rows) == 1 and rows[0]["backend_config"] == {"nthread": 0}
    assert "0 threads" in rows[0]["device"]
    assert rows[0]["backend_choices"] == {}  # the backend describes nothing


def test_bench_records_what_the_warp_backend_chose():
    """``backend_choices``: each fused part True where it ran, else why not."""
    pytest.importorskip("mujoco_warp")
    from riskdr_core.tools import bench
    row = bench.measure(backend="warp", samples=2, domains=1, repeats=1, horizon=0.02,
                        backend_config={"fused_tail": False})
    assert row["backend_choices"] == {"fused_solver": True, "fused_contact": True,
                                      "fused_position": True, "fused_velocity": True,
                                      "fused_tail": "turned off",
                                      # the warm step's world and the bench's two tapes,
                                      # one lane each on the CPU
                                      "fused_solver_lanes": {"1": 1, "2": 1},
                                      "fused_contact_lanes": {"1": 1, "2": 1}}


def test_bench_isolated_timeout_gives_an_error_row():
    from riskdr_core.tools import bench
    row = bench.measure_isolated(timeout=1.0, backend="mujoco", samples=4, domains=1,
                                 repeats=1, horizon=0.02)
    assert row["error"].startswith("timed out") and row["replan_ms_median"] is None
    assert {"backend", "samples", "domains", "floor_ratio", "device"} <= set(row)


def test_bench_backend_option_reaches_the_plugin(cli_main):
    code, out, _ = cli_main(["bench", "--backend", "mujoco", "-K", "4", "-R", "1",
                             "--repeats", "1", "--horizon", "0.02", "--in-process", "--json",
                             "--option", "mujoco.chunk_size=2", "--option", "mujoco.nthread=1"])
    assert code == 0
    row = json.loads(out.strip().splitlines()[-1])
    assert row["backend_config"] == {"chunk_size": 2, "nthread": 1}
    code, _, err = cli_main(["bench", "--option", "chunk_size=2"])
    assert code != 0 and "BACKEND.KEY=VALUE" in err


def test_peak_memory_is_measured_where_the_platform_reports_it():
    import jax

    from riskdr_core.tools import bench
    mem = bench.peak_memory_mb()
    assert set(mem) == {"jax_peak_mb", "warp_peak_mb"}
    stats = jax.devices()[0].memory_stats()
    if stats and "peak_bytes_in_use" in stats:
        assert mem["jax_peak_mb"] == pytest.approx(stats["peak_bytes_in_use"] / 2**20)
    else:
        assert mem["jax_peak_mb"] is None


def test_bench_task_option_times_another_task(cli_main):
    result = CliRunner().invoke(app, [
        "bench", "--json", "--task", "pivot", "--backend", "mujoco", "-K", "4", "-R", "1",
        "--repeats", "1", "--horizon", "0.03", "--in-process"])
    assert result.exit_code == 0, result.output
    (row,) = _lines(result.stdout)
    assert row["task"] == "pivot" and row["domains"] == 1
    code, _, err = cli_main(["bench", "--task", "nosuch", "-R", "1"])
    assert code == 2 and "no such task" in err and len(err.strip().splitlines()) == 1


def test_bench_config_times_a_run_files_task(cli_main, tmp_path, monkeypatch):
    """``--config FILE``: the task of a run (or study) file, its config included, its
    model path taken from the file's folder whatever the current directory; a file
    without a task, a ``--task`` that disagrees, or a bad task config: one line, exit 2."""
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "mjcf_ledge"
    monkeypatch.chdir(tmp_path)
    code, out, err = cli_main([
        "bench", "--json", "--config", str(example / "study.toml"), "--backend", "mujoco",
        "-K", "4", "-R", "1", "--repeats", "1", "--horizon", "0.03", "--in-process"])
    assert code == 0, err
    (row,) = _lines(out)
    assert row["task"] == "mjcf" and row["replan_ms_median"] > 0
    assert row["task_config"]["model"] == str(example / "ledge.xml")
    (tmp_path / "none.toml").write_text("seed = 1\n")
    (tmp_path / "bad.toml").write_text('[task]\nname = "pivot"\n[task.config]\nwieght = 1\n')
    for argv, want in (
            (["--config", "none.toml"], "no [task] table"),
            (["--config", str(example / "run.toml"), "--task", "pivot"], "differ"),
            (["--config", "bad.toml"], "wieght")):
        code, _, err = cli_main(["bench", "-R", "1", "--backend", "mujoco", *argv])
        assert code == 2 and want in err and len(err.strip().splitlines()) == 1, err


def test_isolating_parent_keeps_jax_off_the_gpu():
    """`riskdr bench` (isolated measurements) must not start JAX on a GPU in the parent:
    building a task there runs JAX, which on a GPU would preallocate the memory the
    measuring children need. The parent pins its own JAX to the CPU before any check."""
    import subprocess
    import sys

    code = ("import contextlib, jax\n"
            "from riskdr_core.cli.main import app\n"
            "from riskdr_core.cli.bench import _check_memory\n"
            "with contextlib.suppress(BaseException):\n"
            "    app(['bench', '--backend', 'mujoco', '--task', 'nosuch'], "
            "standalone_mode=False)\n"
            "_check_memory(['mjx', 'mujoco'], 128, [4], 0.5, False)\n"
            "from jax._src import xla_bridge\n"
            "print('PLATFORMS', jax.config.jax_platforms, sorted(xla_bridge._backends))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True).stdout
    assert "PLATFORMS cpu ['cpu']" in out
