"""Test-session setup: a persistent XLA compilation cache shared by all test processes.

Only the tests do this (the library never touches global JAX settings on import). The cache
lives under pytest's cache dir, so repeated runs and xdist workers reuse compiled physics.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import pytest


def pytest_configure(config: pytest.Config) -> None:
    cache = os.environ.get("RISKDR_TEST_JAX_CACHE") or str(
        config.rootpath / ".pytest_cache" / "jax-cache")
    os.makedirs(cache, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture
def cli_main(capsys):
    """Call the console-script entry point ``riskdr_core.cli.main.main`` in-process.

    Returns ``run(argv, capsys) -> (exit code, stdout, stderr)``; unlike typer's CliRunner it
    goes through ``main()``'s error handling (one line, exit 2, no traceback).
    """
    import sys

    from riskdr_core.cli.main import main

    def run(argv, _capsys=None):
        old = sys.argv
        sys.argv = ["riskdr", *argv]
        code = 0
        try:
            main()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        finally:
            sys.argv = old
        out = capsys.readouterr()
        return code, out.out, out.err

    return run


@pytest.fixture
def two_host_devices():
    """Run a Python ``child`` in a subprocess on two XLA host CPU devices (XLA reads the
    device count when JAX starts its backends, so never in this process).

    Returns ``run(child, *args, timeout=900) -> dict``: the child gets the compilation
    cache dir as ``sys.argv[1]`` (``""`` for none) and ``args`` after it, prints
    ``RESULT<json>``; the parsed JSON is returned (a non-zero exit fails with its stderr).
    """
    def run(child: str, *args: object, timeout: float = 900) -> dict:
        env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
                   JAX_PLATFORMS="cpu")
        cache = jax.config.jax_compilation_cache_dir or ""
        r = subprocess.run([sys.executable, "-c", child, cache, *map(str, args)], env=env,
                           capture_output=True, text=True, timeout=timeout)
        assert r.returncode == 0, r.stderr[-3000:]
        return json.loads(r.stdout.split("RESULT", 1)[1])

    return run


@pytest.fixture
def wait_for_first_cell():
    """``wait(proc, cells_dir, poll)``: wait (up to 300 s) until a `riskdr study` subprocess
    ``proc`` has committed a cell into ``cells_dir``, then check it is still running."""
    import time

    def wait(proc, cells_dir, poll):
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if cells_dir.is_dir() and list(cells_dir.glob("*.json")):
                break
            time.sleep(poll)
        assert proc.poll() is None, proc.stdout.read().decode()

    return wait


@pytest.fixture(scope="session")
def pusht():
    """Push-T's task, default sampler, planner ``MjModel`` (10 ms) and randomized fields."""
    from riskdr_core import registry
    from riskdr_core.episode.core import theta_fields

    task = registry.load("tasks", "pusht")
    sampler = registry.load("samplers", "pusht")
    model = task.make_model(0.01)
    return task, sampler, model, theta_fields(sampler, model)
