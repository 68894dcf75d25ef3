"""A local Ray cluster that ends with the driver that started it, however the driver ends.

``ray.init()`` without an address starts a local cluster as children of the driver (GCS,
raylet, dashboard, monitors; the raylet then starts its agents and the workers). When the
driver is killed (SIGKILL, a closed terminal), Ray ends most of them, but the raylet's
``DashboardAgent`` and ``RuntimeEnvAgent`` were still alive a minute later.

:func:`start` runs this module as a process of its own session (a Ctrl-C or a hang-up of
the driver's terminal does not reach it), given the cluster's first processes, with a pipe
from the driver on its stdin. Every :data:`POLL_S` seconds it records those processes and
their descendants (a ``psutil.Process`` each, which knows its start time, so a reused PID
is never mistaken for one of them). When the pipe closes (the driver ended, normally or
not: the kernel closes a dead process's end) it sends SIGTERM to every recorded process
still alive and to their descendants, SIGKILL to those left after :data:`GRACE_S`, and
exits. Nothing else is touched: no other Ray cluster on the machine, no process the
driver started before the cluster.

Run directly: ``python -m riskdr_ray.watchdog PID...`` (watches until stdin closes).
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from typing import Any

POLL_S = 0.5
"""Seconds between two records of the cluster's processes."""

GRACE_S = 5.0
"""Seconds the cluster's processes get between SIGTERM and SIGKILL."""


def _psutil() -> Any:
    try:
        import psutil
    except ImportError:  # Ray vendors it (ray/thirdparty_files, on sys.path once imported)
        import importlib

        importlib.import_module("ray")
        psutil = importlib.import_module("psutil")
    return psutil


def new_children(since: float, exclude: Iterable[int] = ()) -> list[int]:
    """PIDs of this process's descendants started at or after ``since`` (``time.time()``)
    but those in ``exclude``: the processes of a cluster this process just started."""
    psutil = _psutil()
    out = []
    skip = set(exclude)
    for p in psutil.Process().children(recursive=True):
        with contextlib.suppress(psutil.Error):
            if p.pid not in skip and p.create_time() >= since - 1.0:  # clock ticks
                out.append(p.pid)
    return out


def start(pids: Iterable[int]) -> subprocess.Popen[bytes] | None:
    """Start a watchdog of the processes ``pids`` (and their descendants) that ends them
    when this process ends or calls :func:`stop`; None where there is nothing to watch or
    no ``select`` on pipes (not POSIX)."""
    pids = list(pids)
    if not pids or os.name != "posix":
        return None
    return subprocess.Popen([sys.executable, "-m", "riskdr_ray.watchdog", *map(str, pids)],
                            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def stop(proc: subprocess.Popen[bytes] | None) -> None:
    """Close the watchdog's pipe and wait until it has ended what is left of the cluster."""
    if proc is None:
        return
    with contextlib.suppress(OSError):
        assert proc.stdin is not None
        proc.stdin.close()
    try:
        proc.wait(timeout=2 * GRACE_S + 10)
    except subprocess.TimeoutExpired:
        proc.kill()


def watch(pids: Iterable[int], fd: int = 0) -> list[int]:
    """Record ``pids`` and their descendants until ``fd`` reaches its end, then end them
    (SIGTERM, then SIGKILL after :data:`GRACE_S`). Returns the PIDs it signalled."""
    psutil = _psutil()
    known: dict[tuple[int, float], Any] = {}

    def add(p: Any) -> None:
        with contextlib.suppress(psutil.Error):
            known.setdefault((p.pid, p.create_time()), p)

    for pid in pids:
        with contextlib.suppress(psutil.Error):
            add(psutil.Process(pid))

    def record() -> None:
        for p in list(known.values()):
            with contextlib.suppress(psutil.Error):
                if p.is_running():
                    for child in p.children(recursive=True):
                        add(child)

    while True:
        ready, _, _ = select.select([fd], [], [], POLL_S)
        if ready and not os.read(fd, 4096):
            break
        record()
    record()
    alive = running(known.values())
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for p in running(alive):
            with contextlib.suppress(psutil.Error):
                p.send_signal(sig)  # psutil checks the start time: never a reused PID
        deadline = time.monotonic() + GRACE_S
        while running(alive) and time.monotonic() < deadline:
            time.sleep(0.05)
    return [p.pid for p in alive]


def running(procs: Iterable[Any]) -> list[Any]:
    """The ``psutil.Process`` es of ``procs`` that still run (a zombie has ended)."""
    psutil = _psutil()
    out = []
    for p in procs:
        with contextlib.suppress(psutil.Error):
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
    return out


def _main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver's Ctrl-C is the driver's
    watch([int(a) for a in argv])
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
