"""Executors: the ``riskdr.executors`` group, ``local`` and ``ray``.

One tiny study (native MuJoCo backend, K=8, 0.1 s horizon, 0.2 s episodes, R in {0, 2},
mean/max, 2 seeds: two compile groups) runs with the local executor and on a local Ray
cluster (2 CPUs, loopback, started once per session); trials must be equal bit for bit
(all but the wall-time columns), while one Ray worker is killed mid-call (SIGKILL of its
process): its call is resubmitted, no cell is lost or duplicated. A ``riskdr study --executor ray``
driver is killed and the study resumes from its committed cells. Ray workers get the test
session's persistent compilation cache (the driver's), so repeated runs compile little.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import riskdr_core as rd
from riskdr_core import grid as G  # noqa: N812
from riskdr_core import study as S  # noqa: N812

TIMING = ("planning_ms", "planning_ms_per_seed")


def tiny_dict(grid=None, seeds=2, **study):
    return {"backend": {"name": "mujoco"}, "planner": {"samples": 8, "horizon": 0.1},
            "episode": {"seconds": 0.2},
            "study": {"seeds": seeds, **study,
                      "grid": grid if grid is not None else
                      {"episode.domains": [0, 2], "risk.name": ["mean", "max"]}}}


def rows(res):
    """trials.csv rows without the wall-time columns."""
    return [{k: v for k, v in t.items() if k not in TIMING} for t in res.trials]


def csv_text(out):
    """trials.csv as text lines, without the wall-time columns."""
    lines = [ln.split(",") for ln in (out / "trials.csv").read_text().splitlines()]
    keep = [i for i, h in enumerate(lines[0]) if h not in TIMING]
    return [",".join(ln[i] for i in keep) for ln in lines]


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "res"
    res = S.run_study(tiny_dict(), out, log=lambda m: None, figures=False)
    assert res.complete and len(res.computed) == 4
    return out, res


@pytest.fixture(scope="session")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             logging_level="WARNING", configure_logging=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


# ------------------------------------------------------------------------------ protocol
def test_executors_are_plugins(tmp_path):
    assert {"local", "ray"} <= set(rd.names("executors"))
    assert isinstance(rd.load("executors", "local"), rd.Executor)
    with pytest.raises(rd.PluginNotFoundError, match="available: local, ray"):
        S.run_study(tiny_dict(), tmp_path / "unused", executor="nope")
    assert not (tmp_path / "unused").exists()  # a bad executor: nothing written


def test_units_split_into_the_calls_of_the_local_executor():
    cfg = G.load_study(tiny_dict(cells_per_call=2, grid={"risk.name": ["mean", "max", "min"]}))
    (group,) = S.group_cells(G.expand(cfg))
    unit = rd.WorkUnit(0, group, group.cells, (1, 2), None, 2)
    assert [len(u.cells) for u in unit.calls()] == [1, 1, 1]  # a host backend: 1 per call
    mjx = G.load_study(dict(tiny_dict(cells_per_call=2, grid={"risk.name": ["mean", "max",
                                                                            "min"]}),
                            backend={"name": "mjx"}))
    (group,) = S.group_cells(G.expand(mjx))
    unit = rd.WorkUnit(0, group, group.cells, (1, 2), None, 2)
    assert [[c.id for c in u.cells] for u in unit.calls()] == [
        [c.id for c in group.cells[:2]], [group.cells[2].id]]


def test_duplicate_results_are_dropped(local_run, tmp_path):
    """A third-party executor may hand a cell twice: the driver commits it once."""
    answers = []

    def run(units, commit, log):
        for unit in units:
            for result in rd.run_unit(unit):  # compiled episodes are cached in-process
                answers.append((commit(result), commit(result)))

    seen = []
    res = S.run_study(tiny_dict(), tmp_path / "res", log=lambda m: None, figures=False,
                      executor=rd.Executor("twice", run),
                      on_cell=lambda c, t: seen.append(c.id))
    # R0-max is written from R0-mean's trials: the executor is handed 3 of the 4 cells
    assert answers == [(True, False)] * 3 and sorted(seen) == sorted(set(seen))
    assert len(seen) == 4
    assert rows(res) == rows(local_run[1])


def test_ray_missing_exits_2_with_the_install_hint(tmp_path):
    child = ("import sys; sys.modules['ray'] = None; sys.argv = ['riskdr'] + sys.argv[1:]; "
             "from riskdr_core.cli.main import main; main()")
    out = tmp_path / "res"
    r = subprocess.run([sys.executable, "-c", child, "study", "--preset", "quick",
                        "--executor", "ray", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == 'error: executor "ray" needs Ray: pip install "riskdr[ray]"'
    assert not out.exists()


@pytest.mark.parametrize("flag", [["--workers", "2"], ["--cpus-per-worker", "2"],
                                  ["--max-retries", "1"]])
def test_ray_options_need_the_ray_executor(capsys, cli_main, flag):
    code, _, err = cli_main(["study", "--preset", "quick", *flag], capsys)
    assert code == 2 and "--executor ray" in err and len(err.strip().splitlines()) == 1


def test_ray_flags_reach_the_plugin_config(capsys, cli_main, tmp_path):
    """--cpus-per-worker is the ray plugin's cpus_per_worker: its bound is checked before
    Ray starts, in one line naming the field; nothing is written."""
    pytest.importorskip("ray")
    out = tmp_path / "res"
    code, _, err = cli_main(["study", "--preset", "quick", "--executor", "ray",
                             "--cpus-per-worker", "0", "--out", str(out)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "'ray'" in err and "cpus_per_worker" in err
    assert not out.exists()


def test_out_of_process_executor_keeps_the_driver_off_the_gpu():
    """With ``--executor ray`` the driver computes no cell: it pins its own JAX to the CPU
    before the memory check builds the task (which runs JAX), so that on a GPU machine it
    does not preallocate the GPU its workers use. The local executor leaves JAX alone."""
    pytest.importorskip("ray")
    assert rd.load("executors", "ray").in_process is False
    assert rd.load("executors", "local").in_process is True
    code = ("import sys, jax\n"
            "from riskdr_core.cli.main import app\n"
            "try:\n"
            "    app(['study', '--preset', 'quick', '--executor', sys.argv[1],\n"
            "         '--set', 'planner.samples=100000', '--set',\n"
            "         'study.grid.episode.domains=[4096]', '--set',\n"
            "         'study.figure_domains=[4096]', '--out', sys.argv[2]],\n"
            "        standalone_mode=False)\n"
            "except Exception as exc:\n"
            "    print('ERROR', exc)\n"
            "print('PLATFORMS', jax.config.jax_platforms)\n")
    for exe, platforms in (("ray", "cpu"), ("local", "None")):
        proc = subprocess.run([sys.executable, "-c", code, exe, "/nonexistent/out"],
                              capture_output=True, text=True, timeout=300)
        # refused by the memory check (nothing ran), after the executor was chosen
        assert "largest cell needs about" in proc.stdout, proc.stdout + proc.stderr
        assert f"PLATFORMS {platforms}" in proc.stdout


# ------------------------------------------------------------------------------ ray
def _our_workers(method: str) -> list[int]:
    """PIDs of this session's Ray actor processes now running ``CellWorker.<method>``
    (descendants of this process; Ray sets their process title)."""
    def ancestors(pid):
        while pid > 1:
            try:
                pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                return
            yield pid

    me = os.getpid()
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if cmd.startswith(f"ray::CellWorker.{method}") and me in ancestors(int(d.name)):
            found.append(int(d.name))
    return found


def test_ray_equals_local_despite_a_killed_worker(ray_cluster, local_run, tmp_path):
    """On 2 Ray workers, one of them SIGKILLed in the middle of a call: the call is
    resubmitted to a new worker, every cell is committed once and trials.csv equals the
    local executor's bit for bit (but for the wall-time columns)."""
    killed: list[int] = []
    stop = threading.Event()

    def killer():
        while not stop.is_set() and not killed:
            for pid in _our_workers("run"):  # a worker in the middle of a call
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
            time.sleep(0.01)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    notes, seen = [], []
    try:
        res = S.run_study(tiny_dict(), tmp_path / "res", log=notes.append, figures=False,
                          executor="ray", on_cell=lambda c, t: seen.append(c.id))
    finally:
        stop.set()
        thread.join()
    assert len(killed) == 1
    assert any("died" in n and "resubmitting" in n for n in notes), notes
    assert res.complete and sorted(seen) == sorted(c.id for c in res.cells)  # each once
    assert rows(res) == rows(local_run[1])  # floats compare exactly
    assert csv_text(tmp_path / "res") == csv_text(local_run[0])


def _ray_driver(tmp_path, workers):
    """A `riskdr study --executor ray` driver of an 8-cell study, in a session of its own
    (its process group holds the local Ray cluster it starts): (study file, out, process)."""
    spec = tmp_path / "kill.toml"
    spec.write_text(
        "[backend]\nname = \"mujoco\"\n[planner]\nsamples = 8\nhorizon = 0.1\n"
        "[episode]\nseconds = 0.2\ndomains = 2\n[study]\nseeds = 2\n[study.grid]\n"
        "\"algorithm.config.sigma\" = [0.2, 0.3, 0.5, 0.6]\n\"risk.name\" = [\"mean\", \"max\"]\n")
    out = tmp_path / "res"
    proc = subprocess.Popen(
        [sys.executable, "-m", "riskdr_core.cli.main", "study", str(spec), "--out", str(out),
         "--no-progress", "--no-figures", "--executor", "ray", "--workers", str(workers)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))
    return spec, out, proc


@pytest.mark.slow
def test_ray_killed_driver_resumes(local_run, tmp_path, wait_for_first_cell):
    """SIGKILL a `riskdr study --executor ray` driver (with the local Ray cluster it started:
    its process group) after its first cell, then resume (in this process, with the local
    executor: the committed cells are the same files)."""
    pytest.importorskip("ray")
    spec, out, proc = _ray_driver(tmp_path, workers=2)
    cells_dir = out / "cells"
    try:
        wait_for_first_cell(proc, cells_dir, poll=0.01)
        seen = sorted(p.name for p in cells_dir.glob("*.json"))
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and the Ray cluster it started
        proc.wait(60)
        text = proc.stdout.read().decode()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.stdout.close()
    kept = {p.name: p.stat().st_mtime_ns for p in cells_dir.glob("*.json")}
    assert 1 <= len(kept) < 8, (seen, text[-2000:])
    res = S.run_study(G.load_study(spec), out, log=lambda m: None, figures=False)
    assert res.complete and len(res.trials) == 16
    assert len(res.skipped) == len(kept) and len(res.computed) == 8 - len(kept)
    assert all(p.stat().st_mtime_ns == kept[p.name] for p in cells_dir.glob("*.json")
               if p.name in kept)
    assert not list(cells_dir.glob(".*"))


@pytest.mark.slow
def test_ray_local_cluster_ends_with_its_killed_driver(tmp_path, wait_for_first_cell):
    """SIGKILL of the driver alone (not its process group, as a crash or the OOM killer
    does it): every process of the local Ray cluster it started (GCS, raylet, dashboard,
    the raylet's DashboardAgent and RuntimeEnvAgent, the workers) ends within seconds."""
    pytest.importorskip("ray")
    psutil = pytest.importorskip("psutil")  # Ray vendors it
    from riskdr_ray.watchdog import running  # still running, zombies excluded
    _, out, proc = _ray_driver(tmp_path, workers=1)
    cluster: list = []
    try:
        wait_for_first_cell(proc, out / "cells", poll=0.05)
        cluster = psutil.Process(proc.pid).children(recursive=True)
        titles = " ".join(" ".join(p.cmdline()) for p in cluster if p.is_running())
        assert "DashboardAgent" in titles and "RuntimeEnvAgent" in titles, titles
        os.kill(proc.pid, signal.SIGKILL)  # the driver only
        proc.wait(60)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and running(cluster):
            time.sleep(0.2)
        left = [(p.pid, " ".join(p.cmdline())[:80]) for p in running(cluster)]
        assert not left, left
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        for p in running(cluster):  # never leave a process behind
            with contextlib.suppress(psutil.Error):
                p.kill()
        proc.stdout.close()


def test_watchdog_ends_the_watched_tree_and_nothing_else():
    """The watchdog of a local cluster, on a plain process tree: when its pipe closes it
    ends the watched processes and the children they started since (here a grandchild
    started after the watchdog), and leaves an unrelated process alone."""
    pytest.importorskip("ray")
    psutil = pytest.importorskip("psutil")
    from riskdr_ray import watchdog

    tree = subprocess.Popen([sys.executable, "-c",
                             "import subprocess, sys, time; time.sleep(1.0); "
                             "subprocess.Popen(['sleep', '300']); time.sleep(300)"])
    other = subprocess.Popen(["sleep", "300"])
    guard = None
    try:
        guard = watchdog.start([tree.pid])
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not psutil.Process(tree.pid).children():
            time.sleep(0.05)
        (grandchild,) = psutil.Process(tree.pid).children()
        time.sleep(3 * watchdog.POLL_S)  # recorded
        watchdog.stop(guard)
        assert guard.returncode == 0
        assert tree.wait(10) == -signal.SIGTERM
        assert not watchdog.running([grandchild])
        assert other.poll() is None
    finally:
        for p in (tree, other):
            p.kill()
            p.wait()
        if guard is not None and guard.poll() is None:
            guard.kill()
