"""The tutorials' runnable files (``examples/``), executed with tiny sizes.

The example packages are installed once (``pip install --no-deps --no-build-isolation
--target``) and every tutorial command runs in a subprocess with ``PYTHONPATH`` pointing at
them, two at a time (each is mostly one single-threaded XLA compile). Push-T runs of the
plugin tutorials use the native ``mujoco`` backend (no MJX compile); the new-task and library
tutorials compile MJX episodes.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
PACKAGES = ("riskdr-mean-cvar", "riskdr-rank-spc", "riskdr-cartpole")
# test-only: unoptimized XLA compiles MJX episodes ~2x faster; the runs are tiny
FAST_XLA = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
CLI = [sys.executable, "-m", "riskdr_core.cli.main"]
TINY = ["--set", "planner.samples=4", "--set", "planner.horizon=0.1"]


def _jobs(out: Path) -> dict[str, list[str]]:
    """Tutorial commands, longest first."""
    return {
        "library": [sys.executable, str(EXAMPLES / "library_usage.py"), "--out",
                    str(out / "library"), "--samples", "4", "--horizon", "0.1", "--domains",
                    "2", "--seconds", "0.04", "--seeds", "2"],
        "library_mujoco": [sys.executable, str(EXAMPLES / "library_usage.py"), "--out",
                           str(out / "library_mujoco"), "--samples", "4", "--horizon", "0.1",
                           "--domains", "2", "--seconds", "0.04", "--seeds", "2",
                           "--backend", "mujoco"],
        "cartpole": [*CLI, "run", "--task", "cartpole", "--domains", "2", "--samples", "8",
                     "--seconds", "0.2", "--set", "planner.horizon=0.2", "--no-video",
                     "--out", str(out / "cartpole")],
        "study": [*CLI, "study", str(EXAMPLES / "mean_cvar_study.toml"), "--out",
                  str(out / "study"), "--no-progress", *TINY, "--set", "episode.seconds=0.06",
                  "--set", "study.seeds=2", "--set", "study.grid.episode.domains=[2]",
                  "--set", "backend.name=mujoco"],
        "spc_comparison": [*CLI, "study", str(EXAMPLES / "spc_comparison_study.toml"),
                           "--out", str(out / "spc_comparison"), "--no-progress", *TINY,
                           "--set", "episode.seconds=0.04", "--set", "study.seeds=1",
                           "--set", 'study.grid.algorithm.name=["cma_es"]',
                           "--set", "study.grid.episode.domains=[2]",
                           "--set", "study.figure_domains=[2]",
                           "--set", "backend.name=mujoco", "--no-figures"],
        "claims": ["bash", "-c", " && ".join([
            " ".join([*CLI, "study", "--preset", "paper", "--out", str(out / "claims"),
                      "--no-progress", "--no-figures", "--no-report", *TINY,
                      "--set", "episode.seconds=0.06", "--set", "study.seeds=2",
                      "--set", "'study.grid.episode.domains=[0,2]'",
                      "--set", "'study.figure_domains=[0,2]'", "--set", "backend.name=mujoco"]),
            " ".join([sys.executable, str(EXAMPLES / "paper_claims.py"), str(out / "claims")])
        ])],
        "spc_run": [*CLI, "run", "--algorithm", "rank_weighted", "--backend", "mujoco",
                    "--domains", "2", "--samples", "4", "--seconds", "0.06", *TINY[2:],
                    "--no-video", "--out", str(out / "spc")],
        "spc_demo": [sys.executable, str(EXAMPLES / "riskdr-rank-spc" / "demo.py"),
                     "--iterations", "40", "--samples", "16", "--domains", "4"],
    }


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Install the example packages, then start every tutorial command (2 at a time)."""
    tmp = tmp_path_factory.mktemp("examples")
    site = tmp / "site"
    for name in PACKAGES:
        src = tmp / "src" / name  # a copy: building must not write into the repository
        shutil.copytree(EXAMPLES / name, src, ignore=shutil.ignore_patterns(
            "build", "*.egg-info", "__pycache__"))
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                        "--no-build-isolation", "--target", str(site), str(src)],
                       check=True, capture_output=True, text=True)
    env = {**os.environ, "PYTHONPATH": str(site), "MPLBACKEND": "Agg",
           "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + " " + FAST_XLA).strip()}
    out = tmp / "out"
    pool = ThreadPoolExecutor(max_workers=2)
    futures: dict[str, Future] = {
        name: pool.submit(subprocess.run, argv, cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
        for name, argv in _jobs(out).items()}
    yield out, futures
    pool.shutdown(wait=True, cancel_futures=True)


def _done(runs, name: str) -> tuple[Path, str]:
    out, futures = runs
    proc = futures[name].result()
    assert proc.returncode == 0, (f"{name} failed:\n{proc.stdout[-3000:]}\n"
                                  f"{proc.stderr[-5000:]}")
    return out, proc.stdout


# examples that other test files run: the mjcf task's (tests/test_mjcf*.py) and the
# serve plant (tests/test_serve.py)
ELSEWHERE = {"mjcf_pivot": "test_mjcf_pivot.py", "mjcf_ledge": "test_mjcf_conformance.py",
             "serve_plant.py": "test_serve.py", "realtime_cpu_study.toml": "test_realtime.py"}


def test_every_example_is_exercised():
    have = {p.name for p in EXAMPLES.iterdir() if not p.name.startswith((".", "__"))}
    assert have == {*PACKAGES, "mean_cvar_study.toml", "spc_comparison_study.toml",
                    "library_usage.py", "paper_claims.py", *ELSEWHERE}
    for name, test in ELSEWHERE.items():
        assert name in (Path(__file__).parent / test).read_text(), (name, test)


@pytest.mark.slow
def test_paper_claims_on_a_tiny_paper_grid(runs):
    _, stdout = _done(runs, "claims")
    assert "## The claims" in stdout
    verdicts = [line for line in stdout.splitlines() if line.startswith("| 1.")
                or line.startswith(("| 2.", "| 3.", "| 4."))]
    assert len(verdicts) == 4
    assert all(any(v in line for v in ("**holds**", "**does not hold**", "**inconclusive**"))
               for line in verdicts)
    assert "| 2 | max |" in stdout and "| 0 | any (R = 0) |" in stdout


def test_risk_plugin_study(runs):
    out, _ = _done(runs, "study")
    d = out / "study"
    for f in ("summary.md", "trials.csv", "fig2a_cost.png", "fig2b_position_error.png",
              "study.json"):
        assert (d / f).is_file(), f
    with open(d / "trials.csv") as fh:
        rows = list(csv.DictReader(fh))
    cells = {r["cell"] for r in rows}
    assert len(rows) == 6 and len(cells) == 3  # mean, cvar, mean_cvar x 2 seeds
    assert any("mean_cvar" in c for c in cells)
    assert all(float(r["time_avg_cost"]) > 0 for r in rows)


def test_spc_comparison_study(runs):
    out, _ = _done(runs, "spc_comparison")
    with open(out / "spc_comparison" / "trials.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2  # cma_es x R = 2 x {mean, min} x 1 seed
    assert {r["algorithm.name"] for r in rows} == {"cma_es"}
    assert {r["risk.name"] for r in rows} == {"mean", "min"}


def test_spc_plugin_demo(runs):
    _, stdout = _done(runs, "spc_demo")
    assert "rank_weighted (riskdr-rank-spc)" in stdout
    assert "invariant to monotone transforms" in stdout


def test_spc_plugin_closed_loop(runs):
    out, _ = _done(runs, "spc_run")
    cfg = json.loads((out / "spc" / "config.json").read_text())["config"]
    assert cfg["algorithm"]["name"] == "rank_weighted"
    m = json.loads((out / "spc" / "metrics.json").read_text())
    assert m["replans"] == 3 and m["time_avg_cost"] > 0


def test_new_task(runs):
    out, _ = _done(runs, "cartpole")
    cfg = json.loads((out / "cartpole" / "config.json").read_text())["config"]
    assert cfg["task"]["name"] == "cartpole"
    m = json.loads((out / "cartpole" / "metrics.json").read_text())
    assert m["replans"] == 10 and 0 <= m["final_angle_error"] < 1.0  # its own error names


@pytest.mark.parametrize("job", ["library", "library_mujoco"])
def test_library_usage(runs, job):
    """The library tutorial on a jittable (mjx) and on a host (mujoco) backend."""
    out, stdout = _done(runs, job)
    assert (out / job / "position_error.png").is_file()
    assert "CVaR_0.5 of each tape: [6.5 4. ]" in stdout
    assert "no recompile" in stdout
