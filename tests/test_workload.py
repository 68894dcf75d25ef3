"""The up-front time and output-size estimate (riskdr_core.experiment.workload): what it
counts, its calibration against measured runs, the refusals and their force flags."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from riskdr_core.errors import ConfigError
from riskdr_core.experiment import grid, workload
from riskdr_core.experiment.config import validate_run
from riskdr_core.experiment.resolve import resolve

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--backend", "mujoco", "--samples", "4", "--domains", "1", "--set",
        "planner.horizon=0.1", "--set", "planner.knots=2", "--seconds", "0.1", "--no-video"]


def _resolved(seconds=7.0, K=128, R=4, backend="mujoco"):
    return resolve(validate_run({"backend": {"name": backend}, "task": {"name": "pusht"},
                                 "episode": {"seconds": seconds, "domains": R},
                                 "planner": {"samples": K}}))


def test_time_scales_with_replans_tapes_and_domains():
    cost = workload.COSTS["mujoco", "cpu"]
    base = workload.run_workload(_resolved(), video=False)
    step = cost.step / workload.usable_cores()
    per_replan = cost.floor + 4 * 128 * 50 * step + 7 * step  # 7 ms: 7 true-model steps
    assert base.seconds - cost.compile == pytest.approx(350 * per_replan, rel=0.05)
    longer = workload.run_workload(_resolved(seconds=70.0), video=False)
    assert longer.seconds - cost.compile == pytest.approx(
        10 * (base.seconds - cost.compile), rel=1e-6)
    wider = workload.run_workload(_resolved(K=256, R=8), video=False)
    assert wider.seconds - cost.compile > 3.5 * (base.seconds - cost.compile)


def test_a_huge_episode_is_refused_in_one_line_unless_forced(tmp_path):
    est = workload.run_workload(_resolved(seconds=1e7))
    assert est.seconds > 100 * workload.TIME_BOUND_S
    with pytest.raises(ConfigError, match=r"^this run would take about .* days \(500000000 "
                                          r"replans of K = 128 tapes in R = 4 domains, "
                                          r"backend mujoco\), more than the bound of 24 h; "
                                          r".*pass --force to run it anyway$"):
        workload.check(est, tmp_path)
    workload.check(est, tmp_path, force=True)
    workload.check(workload.run_workload(_resolved()), tmp_path)  # the defaults run


@pytest.mark.slow
def test_output_size_is_what_the_run_directory_holds(tmp_path):
    """The estimate counts the files a run writes: trajectory.npz to within its headers,
    the whole directory from above."""
    from riskdr_core.experiment.runner import run_episode

    cfg = validate_run({"backend": {"name": "mujoco"}, "task": {"name": "pusht"},
                        "episode": {"seconds": 0.4, "domains": 1},
                        "planner": {"samples": 4, "horizon": 0.1, "knots": 2}})
    resolved = resolve(cfg)
    run_episode(cfg, tmp_path, video=False, log=lambda _: None, comps=resolved)
    nq, nu, errors, _ = workload._dims(resolved)
    N = 20
    traj = (tmp_path / "trajectory.npz").stat().st_size
    per_replan = 8 + 8 + 4 * (nq + nu + 1 + errors + 1 + 1) + 1
    assert N * per_replan <= traj <= N * per_replan + 4096  # + the arrays' headers
    with np.load(tmp_path / "trajectory.npz") as z:  # every per-replan array was counted
        counted = sum(z[k].nbytes for k in z.files if k != "final_qpos")
    assert counted == N * per_replan
    written = sum(p.stat().st_size for p in tmp_path.iterdir())
    est = workload.run_workload(resolved, video=False)
    assert written <= est.bytes <= written + workload.RUN_FIXED


def test_view_counts_its_traces():
    resolved = _resolved()
    plain = workload.run_workload(resolved, video=False)
    view = workload.run_workload(resolved, video=False, traces=True)
    sites = workload._dims(resolved)[3]
    assert sites == len(resolved.task.trace_sites) > 0
    # positions (K, R, H + 1, nsite, 3) float16 per replan
    assert view.bytes - plain.bytes >= 350 * 128 * 4 * 51 * sites * 3 * 2
    assert view.seconds > plain.seconds


def test_output_over_the_bound_or_the_free_space_is_refused(tmp_path, monkeypatch):
    est = workload.Workload(seconds=1.0, bytes=11 * workload.GiB, detail="x")
    with pytest.raises(ConfigError, match=r"would write about 11.0 GiB \(x\), more than the "
                                          r"bound of 10.0 GiB; .*--force"):
        workload.check(est, tmp_path)
    monkeypatch.setattr(workload, "free_space", lambda out: 1 << 30)
    small = workload.Workload(seconds=1.0, bytes=2 * workload.GiB, detail="x")
    with pytest.raises(ConfigError, match=r"more than the free space at .*, 1.0 GiB"):
        workload.check(small, tmp_path / "new" / "dir")
    workload.check(small, tmp_path, force=True)


def test_an_unwritable_output_is_named_not_taken_for_a_full_disk(tmp_path, monkeypatch):
    """No free space and no new file possible at ``out`` (a virtual filesystem, a read-only
    mount): the line says so instead of asking for less output."""
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(workload, "free_space", lambda out: 0)
    est = workload.Workload(seconds=1.0, bytes=1000, detail="x")
    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    with pytest.raises(ConfigError, match=re.escape(f"cannot write at '{tmp_path / 'out'}': "
                                                    f"a new file in '{tmp_path}' fails: "
                                                    "Permission denied")):
        workload.check(est, tmp_path / "out")
    monkeypatch.undo()
    monkeypatch.setattr(workload, "free_space", lambda out: 0)  # writable, only full
    with pytest.raises(ConfigError, match="more than the free space at"):
        workload.check(est, tmp_path / "out")


def test_free_space_of_a_directory_not_made_yet(tmp_path):
    assert workload.free_space(tmp_path / "a" / "b") == workload.free_space(tmp_path) > 0


def test_duration():
    assert workload.duration(42) == "42 s"
    assert workload.duration(90) == "1.5 min"
    assert workload.duration(86400) == "24 h"
    assert workload.duration(40 * 86400) == "40 days"
    assert workload.duration(1e12) == "3.2e+04 years"


def test_estimates_match_measured_studies(monkeypatch):
    """Within 2x of the wall times measured: the quick preset on a 2-core CPU (README:
    143 s with its figures and report); the paper preset on one H100 with warp
    (docs/performance.md: 519 s of compiling and simulating)."""
    monkeypatch.setattr(workload, "usable_cores", lambda: 2)
    quick = workload.study_workload(grid.plan_study(grid.load_preset("quick", [])))
    assert 143 / 2 <= quick.seconds <= 143 * 2
    paper = workload.study_workload(grid.plan_study(grid.load_preset("paper", [])))
    assert 519 / 2 <= paper.seconds <= 519 * 2
    assert paper.bytes < 64 << 20


def _shipped_studies() -> list[tuple[str, list[str]]]:
    files = sorted(str(p.relative_to(ROOT)) for p in [*ROOT.glob("examples/*.toml"),
                                                        *ROOT.glob("examples/*/study.toml")])
    # the third-party operator of this example changes no size: a built-in in its place
    swap = {"examples/mean_cvar_study.toml":
            ['study.grid.risk=["mean","cvar:alpha=0.25","cvar:alpha=0.5"]']}
    return ([(f"preset:{n}", []) for n, _ in grid.list_presets()]
            + [(f, swap.get(f, [])) for f in files])


@pytest.mark.slow
@pytest.mark.parametrize(("source", "overrides"), _shipped_studies(),
                         ids=[s for s, _ in _shipped_studies()])
def test_no_shipped_study_is_refused(source, overrides, tmp_path):
    study = (grid.load_preset(source.removeprefix("preset:"), overrides)
             if source.startswith("preset:") else grid.load_study(ROOT / source, overrides))
    est = workload.study_workload(grid.plan_study(study))
    assert est.seconds < workload.TIME_BOUND_S / 10 and est.bytes < workload.OUTPUT_BOUND / 100
    workload.check(est, tmp_path)


@pytest.mark.parametrize("example", sorted(p.parent.name for p in ROOT.glob(
    "examples/*/run.toml")))
def test_no_shipped_run_is_refused(example, tmp_path):
    from riskdr_core.experiment.runner import load_config

    cfg = load_config(str(ROOT / "examples" / example / "run.toml"), [], {})
    for traces in (False, True):
        workload.check(workload.run_workload(resolve(cfg), traces=traces), tmp_path)


# ------------------------------------------------------------------------------ the CLI
def test_run_and_view_refuse_a_huge_episode_and_write_nothing(cli_main, tmp_path):
    for command in ("run", "view"):
        out = tmp_path / command
        code, _, err = cli_main([command, "--seconds", "10000000", "--no-video",
                                 "--out", str(out)])
        assert code == 2 and err.count("\n") == 1, err
        assert "would take about" in err and "--force to run it anyway" in err
        assert not out.exists()


def test_run_force_lifts_the_bound(cli_main, tmp_path, monkeypatch):
    monkeypatch.setattr(workload, "TIME_BOUND_S", 1e-3)  # every run is past it
    code, _, err = cli_main(["run", *TINY, "--out", str(tmp_path / "no")])
    assert code == 2 and "more than the bound of 0 s" in err, err
    code, _, err = cli_main(["run", *TINY, "--force", "--out", str(tmp_path / "yes")])
    assert code == 0, err
    assert (tmp_path / "yes" / "trajectory.npz").is_file()


@pytest.mark.slow
def test_study_refuses_a_huge_grid_unless_forced(cli_main, tmp_path, monkeypatch):
    out = tmp_path / "study"
    code, _, err = cli_main(["study", "--preset", "quick", "--no-progress", "--set",
                             "episode.seconds=100000", "--out", str(out)])
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith("error: the study would take about") and "--force-size" in err
    assert not out.exists()
    monkeypatch.setattr(workload, "TIME_BOUND_S", 1e-3)
    tiny = ["study", "--preset", "quick", "--no-progress", "--no-figures", "--no-report",
            "--set", "episode.seconds=0.04", "--set", "study.seeds=1", "--set",
            "study.grid.episode.domains=[1]", "--set", "study.figure_domains=[1]",
            "--set", "study.grid.risk.name=[mean]",
            "--set", "planner.samples=4", "--set", "planner.horizon=0.1", "--set",
            "planner.knots=2", "--out", str(out)]
    code, _, err = cli_main(tiny)
    assert code == 2 and "--force-size" in err, err
    code, _, err = cli_main([*tiny, "--force-size"])
    assert code == 0, err
    assert (out / "trials.csv").is_file()
