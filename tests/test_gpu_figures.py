"""``benchmarks/gpu_figures.sh`` installing offline (``WHEELS=``) on a machine without an index.

The jobs themselves are GPU-sized; with a budget under a minute the script installs, reports
the versions it runs on and leaves every job for a later call, which is what is checked here.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "gpu_figures.sh"


def _run(tmp_path: Path, wheels: Path, site: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "WHEELS": str(wheels), "SITE": str(site),
           "RESULTS": str(tmp_path / "results"), "PYTHON": sys.executable,
           "PIP_NO_INDEX": "1"}
    return subprocess.run(["bash", str(SCRIPT), "30", "r0", "pivot"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def _wheel_with_version(tmp_path: Path, version: str) -> Path:
    """A riskdr wheel of this checkout whose version tells it apart from a checkout build."""
    src = tmp_path / "src"
    src.mkdir()
    pyproject = (ROOT / "pyproject.toml").read_text()
    meta = tomllib.loads(pyproject)
    # the folders the packages live in, as pyproject.toml maps them
    for name in {Path(d).parts[0] for d in meta["tool"]["setuptools"]["package-dir"].values()}:
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    shutil.copy(ROOT / meta["project"]["readme"], src / meta["project"]["readme"])
    assert '\nversion = "' in pyproject
    (src / "pyproject.toml").write_text(
        re.sub(r'\nversion = "[^"]+"', f'\nversion = "{version}"', pyproject, count=1))
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "--no-build-isolation", str(src), "-w", str(wheels)],
                   check=True, capture_output=True, timeout=300)
    (built,) = wheels.glob("riskdr-*.whl")
    assert built.name.startswith(f"riskdr-{version}-")
    return wheels


def test_wheels_install_offline_with_entry_points(tmp_path: Path) -> None:
    # the wheel, not a build of the checkout (version 0.2.0 or so), is what lands in SITE
    version = "0.0.1.dev7"
    wheels = _wheel_with_version(tmp_path, version)
    site = tmp_path / "site"
    proc = _run(tmp_path, wheels, site)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (dist,) = site.glob("riskdr-*.dist-info")
    assert dist.name == f"riskdr-{version}.dist-info"
    entry_points = (dist / "entry_points.txt").read_text()
    assert "pusht = riskdr_pusht.sampler:pusht" in entry_points
    assert (site / "riskdr_core" / "cli" / "main.py").is_file()
    assert "== jax " in proc.stdout
    assert "== out of time: r0 pivot left" in proc.stdout
    assert not (tmp_path / "results" / "r0").exists()


def test_bad_wheel_stops_before_any_job(tmp_path: Path) -> None:
    wheels = tmp_path / "wheels"
    wheels.mkdir()
    (wheels / "broken-1.0-py3-none-any.whl").write_bytes(b"not a zip")
    proc = _run(tmp_path, wheels, tmp_path / "site")
    assert proc.returncode == 3
    assert "== install failed" in proc.stderr
    assert not (tmp_path / "results").exists()


def test_archive_holds_every_finished_job(tmp_path: Path) -> None:
    # a stand-in CLI that writes a results folder as deep as a study's
    fake = tmp_path / "fake_riskdr.sh"
    fake.write_text('while [ $# -gt 0 ]; do [ "$1" = --out ] && out=$2; shift; done\n'
                    'mkdir -p "$out/cells" && echo "{}" > "$out/cells/R0-mean.json"\n')
    archive = tmp_path / "gpu.tgz"
    env = {**os.environ, "RESULTS": str(tmp_path / "results"), "PYTHON": sys.executable,
           "RISKDR": f"bash {fake}", "ARCHIVE": str(archive)}
    proc = subprocess.run(["bash", str(SCRIPT), "90", "r0", "pivot"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    import tarfile

    with tarfile.open(archive) as tar:
        names = set(tar.getnames())
    for job in ("r0", "pivot"):
        assert f"results/{job}/cells/R0-mean.json" in names
        assert f"results/{job}/.done" in names
    assert not archive.with_name("gpu.tgz.part").exists()
