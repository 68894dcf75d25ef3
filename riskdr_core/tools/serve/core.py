"""The server core of ``riskdr serve``, without a transport: the plan board.

A :class:`PlanBoard` holds what the replan loop and the RPC handlers share, behind one lock
that no call holds for longer than a copy:

* the latest **state** a writer sent (checked: sizes, finite values within MuJoCo's limit,
  a timestamp after the writer's last accepted one);
* the **writer lease**: the first client to send a valid state while the lease is free
  holds it; it lapses ``lease`` seconds after the holder's last accepted state, at once
  when the holder's stream ends or when it releases it; a state from any other client is
  refused (``FAILED_PRECONDITION``). Timestamps must increase strictly within one lease;
  a new lease starts afresh (a restarted robot may reset its clock);
* the latest finished **plan**, its **age** (seconds from the server receiving the state
  it was planned from to now, on the server's clock) and whether it is older than the
  ``deadline`` (``stale``);
* a per-client **request limit** (a token bucket of ``max_requests`` per second): a client
  over it is refused (``RESOURCE_EXHAUSTED``) until it slows down;
* the **fault log**: one line per refused request (one per flood), and at most
  :data:`MAX_FAULT_LINES` lines a second in all.

Refusals are :class:`RequestError` exceptions, a gRPC status code's name and a one-line message;
the transport (:mod:`riskdr_core.tools.serve.server`) turns them into statuses.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from riskdr_core.episode.core import MAX_STATE

MAX_FAULT_LINES = 20
"""Fault lines logged per second at most (the rest are counted, and the count is logged)."""

MAX_CLIENT_ID = 128
"""Longest client id accepted (characters)."""


class RequestError(Exception):
    """A refused request: ``code`` is a gRPC status code's name (``INVALID_ARGUMENT``,
    ``OUT_OF_RANGE``, ``FAILED_PRECONDITION``, ``RESOURCE_EXHAUSTED``), the message one
    line."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@dataclass(frozen=True)
class ServeLimits:
    """The server's timing rules.

    Attributes:
      deadline: seconds; a plan whose age exceeds it is flagged ``stale``.
      lease: seconds without an accepted state after which the writer lease lapses.
      max_requests: requests per second and client (a burst of as many is allowed);
        0: no limit.
    """

    deadline: float = 0.1
    lease: float = 1.0
    max_requests: float = 2000.0

    def __post_init__(self) -> None:
        for name in ("deadline", "lease"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value}")
        if not (math.isfinite(self.max_requests) and self.max_requests >= 0):
            raise ValueError(f"max_requests must be >= 0 (0: no limit), got "
                             f"{self.max_requests}")


@dataclass(frozen=True)
class StateSample:
    """An accepted state: ``seq`` counts accepted states (1, 2, ...), ``epoch`` the writer
    leases (a new lease: a new epoch), ``received`` is the server's clock at its arrival."""

    seq: int
    epoch: int
    time: float
    qpos: np.ndarray  # (nq,) float64
    qvel: np.ndarray  # (nv,) float64
    received: float


@dataclass(frozen=True)
class PlanRecord:
    """A finished plan: knots ``(n, nu)`` over ``[state.time, state.time + T]``."""

    plan_id: int
    knots: np.ndarray
    state: StateSample
    latency: float  # seconds the replan computed
    finished: float  # server clock
    nonfinite: int


@dataclass(frozen=True)
class Reply:
    """What a reply carries: the latest plan (None: none yet), its age and stale flag,
    the achieved replan rate (Hz, over the last 5 s)."""

    plan: PlanRecord | None
    age: float
    stale: bool
    rate: float


def _invalid(message: str) -> RequestError:
    return RequestError("INVALID_ARGUMENT", message)


def _vector(name: str, values: Any, size: int, size_name: str) -> np.ndarray:
    try:
        x = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise _invalid(f"{name}: not a list of numbers") from None
    if x.ndim != 1 or x.shape[0] != size:
        n = x.shape[0] if x.ndim == 1 else f"shape {x.shape}"
        raise _invalid(f"{name} has {n} values, the model's {size_name} is {size}")
    bad = np.flatnonzero(~np.isfinite(x) | (np.abs(x) >= MAX_STATE))
    if bad.size:
        i = int(bad[0])
        raise _invalid(f"{name}[{i}] = {float(x[i])!r} is not a finite value below {MAX_STATE:g} "
                       f"({bad.size} such)")
    return x


class PlanBoard:
    """State, lease, plan and limits shared by the replan loop and the RPC handlers.

    Args:
      nq, nv: the sizes of a state's ``qpos`` and ``qvel``.
      limits: :class:`ServeLimits`.
      clock: seconds, monotonic (tests pass a fake one).
      log: one line per call (faults, lease changes).
    """

    def __init__(self, nq: int, nv: int, limits: ServeLimits | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str], None] = print) -> None:
        self.nq, self.nv = int(nq), int(nv)
        self.limits = limits or ServeLimits()
        self.clock = clock
        self.log = log
        self._lock = threading.Lock()
        self._new_state = threading.Condition(self._lock)
        self._writer: str | None = None
        self._writer_seen = -math.inf
        self._epoch = 0
        self._last_time = -math.inf
        self._seq = 0
        self._state: StateSample | None = None
        self._plan: PlanRecord | None = None
        self._finished: deque[float] = deque(maxlen=4096)
        self._latencies: deque[float] = deque(maxlen=512)
        self._ages: deque[tuple[float, float]] = deque(maxlen=4096)
        self._buckets: dict[str, list[float]] = {}  # client -> [tokens, last, flooding]
        self._readers: dict[str, float] = {}  # client -> last GetPlan
        self._fault_window = (-math.inf, 0, 0)  # (start, lines, suppressed)
        self.faults: dict[str, int] = {}

    # ------------------------------------------------------------------ requests
    def admit(self, client: str, rpc: str = "request") -> None:
        """Count a request (``rpc``) of ``client`` against its limit; raises :class:`RequestError`
        (``RESOURCE_EXHAUSTED``) over it, logging once per flood."""
        if len(client) > MAX_CLIENT_ID:
            raise _invalid(f"client_id is {len(client)} characters long, at most "
                           f"{MAX_CLIENT_ID}")
        rate = self.limits.max_requests
        now = self.clock()
        with self._lock:
            b = self._buckets.get(client)
            if b is None:
                if len(self._buckets) > 4096:  # forget clients quiet for a minute
                    self._buckets = {c: v for c, v in self._buckets.items()
                                     if now - v[1] < 60.0}
                b = self._buckets[client] = [max(rate, 1.0), now, 0.0]
            if rate > 0:
                b[0] = min(rate, b[0] + (now - b[1]) * rate)
            b[1] = now
            if rpc == "GetPlan":
                if len(self._readers) > 4096:
                    self._readers = {c: t for c, t in self._readers.items() if now - t < 60}
                self._readers[client] = now
            if b[2] and b[0] >= rate - 1:
                b[2] = 0.0  # quiet for about a second: the flood is over
            if rate > 0 and b[0] < 1:
                first = not b[2]
                b[2] = 1.0
                fault = RequestError("RESOURCE_EXHAUSTED",
                                     f"over {rate:g} requests/s: slow down")
            else:
                if rate > 0:
                    b[0] -= 1
                return
        self.fault(client, rpc, fault, logged=first)
        raise fault

    def submit(self, client: str, t: Any, qpos: Any, qvel: Any) -> StateSample:
        """Store a writer's state; raises :class:`RequestError` for a malformed state
        (``INVALID_ARGUMENT``), a client that does not hold the lease
        (``FAILED_PRECONDITION``) or a stale timestamp (``OUT_OF_RANGE``)."""
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise _invalid("time: not a number") from None
        if not math.isfinite(t):
            raise _invalid(f"time = {t!r} is not finite")
        q = _vector("qpos", qpos, self.nq, "nq")
        v = _vector("qvel", qvel, self.nv, "nv")
        lines = []
        with self._lock:
            now = self.clock()
            if self._writer is not None and now - self._writer_seen > self.limits.lease:
                lines.append(f"writer {self._writer!r}: lease lapsed ({self.limits.lease:g} s "
                             "without a state)")
                self._writer = None
            if self._writer is None:
                self._writer, self._epoch, self._last_time = client, self._epoch + 1, -math.inf
                lines.append(f"writer {client!r}: holds the writer lease")
            elif self._writer != client:
                left = self.limits.lease - (now - self._writer_seen)
                raise RequestError("FAILED_PRECONDITION",
                                   f"the writer lease is held by {self._writer!r} (it lapses "
                                   f"{left:.2f} s from now without a state); read with "
                                   "GetPlan")
            if t <= self._last_time:
                raise RequestError("OUT_OF_RANGE", f"stale state: time {t:.6f} s is not after "
                                                   f"the last accepted {self._last_time:.6f} s")
            self._seq += 1
            self._last_time, self._writer_seen = t, now
            self._state = StateSample(self._seq, self._epoch, t, q, v, now)
            self._new_state.notify_all()
            state = self._state
        for line in lines:
            self.log(line)
        return state

    def release(self, client: str, why: str = "released it") -> bool:
        """Free the lease if ``client`` holds it (logs one line); whether it did."""
        with self._lock:
            held = self._writer == client
            if held:
                self._writer = None
        if held:
            self.log(f"writer {client!r}: {why}; the writer lease is free")
        return held

    def reply(self) -> Reply:
        """The latest plan with its age and stale flag (recorded for the statistics)."""
        with self._lock:
            now = self.clock()
            plan = self._plan
            rate = self._rate(now)
            if plan is None:
                return Reply(None, math.nan, False, rate)
            age = now - plan.state.received
            self._ages.append((now, age))
        return Reply(plan, age, age > self.limits.deadline, rate)

    @property
    def writer(self) -> str | None:
        """The client holding the writer lease (None: free or lapsed)."""
        with self._lock:
            if self._writer is not None and (
                    self.clock() - self._writer_seen > self.limits.lease):
                return None
            return self._writer

    # ------------------------------------------------------------------ the loop's side
    def wait_state(self, timeout: float) -> StateSample | None:
        """The latest state, waiting up to ``timeout`` seconds for a first one."""
        with self._new_state:
            if self._state is None:
                self._new_state.wait(timeout)
            return self._state

    def publish(self, knots: np.ndarray, state: StateSample, latency: float,
                nonfinite: int = 0) -> PlanRecord:
        """Make ``knots`` (planned from ``state``) the latest plan."""
        with self._lock:
            now = self.clock()
            plan_id = 1 if self._plan is None else self._plan.plan_id + 1
            self._plan = PlanRecord(plan_id, np.array(knots, np.float64), state,
                                    float(latency), now, int(nonfinite))
            self._finished.append(now)
            self._latencies.append(float(latency))
            return self._plan

    # ------------------------------------------------------------------ faults, statistics
    def fault(self, client: str, rpc: str, fault: RequestError, logged: bool = True) -> None:
        """Count a refused request and log one line for it (``logged``), at most
        :data:`MAX_FAULT_LINES` a second in all."""
        with self._lock:
            self.faults[fault.code] = self.faults.get(fault.code, 0) + 1
            if not logged:
                return
            start, lines, suppressed = self._fault_window
            now = self.clock()
            if now - start >= 1.0:
                start, lines = now, 0
            if lines >= MAX_FAULT_LINES:
                self._fault_window = (start, lines, suppressed + 1)
                return
            self._fault_window = (start, lines + 1, 0)
        more = f" ({suppressed} more faults were not logged)" if suppressed else ""
        self.log(f"fault: client {client!r} {rpc}: {fault.code}: {fault.message}{more}")

    def _rate(self, now: float, window: float = 5.0) -> float:
        """Replans per second: the intervals between the plans finished in the last
        ``window`` seconds over the time from the first of them to ``now`` (0 below two
        plans; it decays while no plan comes)."""
        recent = [t for t in self._finished if t > now - window]
        if len(recent) < 2 or now <= recent[0]:
            return 0.0
        return (len(recent) - 1) / (now - recent[0])

    def stats(self, window: float = 5.0) -> dict[str, Any]:
        """Achieved replan rate (Hz), replan latency and reply age percentiles (seconds)
        over the last replans and ``window`` seconds, writer, recent readers, faults."""
        with self._lock:
            now = self.clock()
            lat = list(self._latencies)[-256:]
            ages = [a for t, a in self._ages if t > now - window]
            writer = self._writer if now - self._writer_seen <= self.limits.lease else None
            readers = sum(1 for t in self._readers.values() if now - t <= window)
            out = {"rate": self._rate(now), "plans": self._plan.plan_id if self._plan else 0,
                   "states": self._seq, "writer": writer, "readers": readers,
                   "faults": dict(self.faults)}
        out["latency"] = _percentiles(lat)
        out["age"] = _percentiles(ages)
        return out


def _percentiles(xs: Sequence[float]) -> dict[str, float]:
    if not xs:
        return {"p50": math.nan, "p95": math.nan, "max": math.nan}
    a = np.asarray(xs, np.float64)
    return {"p50": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max())}
