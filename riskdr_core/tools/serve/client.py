"""The Python client of ``riskdr serve`` (``riskdr_core.PlanClient``).

::

    import riskdr_core as rd

    with rd.PlanClient("127.0.0.1:50051", client_id="plant") as client:
        print(client.info.nq, client.info.nu, client.info.replan_period)
        with client.stream() as stream:               # the writer: one plan per state
            plan = stream.send(t, qpos, qvel)          # t: the state's time (your clock)
            if plan.ready:
                u = plan.control(t_now)                # the tape at the current time
        plan = rd.PlanClient(address).plan()           # any other client: read-only

Refused requests raise :class:`ServeError` with the status code's name (``code``) and the
server's one-line message. The protocol is ``planner.proto`` (``riskdr serve
--print-proto``); docs/robot.md describes it and the timing model.
"""

from __future__ import annotations

import os
import queue
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import grpc
import numpy as np

from riskdr_core.spc import spline
from riskdr_core.tools.serve import planner_pb2 as pb
from riskdr_core.tools.serve.planner_pb2_grpc import PlannerStub


class ServeError(RuntimeError):
    """A request the server refused or could not answer: ``code`` is the gRPC status code's
    name (``INVALID_ARGUMENT``, ``OUT_OF_RANGE``, ``FAILED_PRECONDITION``,
    ``RESOURCE_EXHAUSTED``, ``UNAVAILABLE``, ...), the message the server's line."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


def _error(exc: grpc.RpcError) -> ServeError:
    code = exc.code() if isinstance(exc, grpc.Call) else None
    details = exc.details() if isinstance(exc, grpc.Call) else str(exc)
    return ServeError(code.name if code is not None else "UNKNOWN", details or "")


@dataclass(frozen=True)
class ServeInfo:
    """What a server plans with (the ``Info`` message): sizes, knot times, control limits
    ``(nu,)``, target ``replan_period``, ``deadline`` and ``lease`` in seconds."""

    task: str
    risk: str
    algorithm: str
    backend: str
    domains: int
    samples: int
    nq: int
    nv: int
    nu: int
    num_knots: int
    horizon: float
    interpolation: str
    knot_times: np.ndarray
    ctrl_low: np.ndarray
    ctrl_high: np.ndarray
    replan_period: float
    deadline: float
    lease: float
    max_requests: float
    version: str

    @classmethod
    def from_message(cls, m: Any) -> ServeInfo:
        return cls(task=m.task, risk=m.risk, algorithm=m.algorithm, backend=m.backend,
                   domains=m.domains, samples=m.samples, nq=m.nq, nv=m.nv, nu=m.nu,
                   num_knots=m.num_knots, horizon=m.horizon, interpolation=m.interpolation,
                   knot_times=np.array(m.knot_times), ctrl_low=np.array(m.ctrl_low),
                   ctrl_high=np.array(m.ctrl_high), replan_period=m.replan_period,
                   deadline=m.deadline, lease=m.lease, max_requests=m.max_requests,
                   version=m.version)


@dataclass(frozen=True)
class ServedPlan:
    """A plan as served: ``knots (n, nu)`` at ``knot_times (n,)`` seconds after
    ``state_time`` (the timestamp of the state it was planned from, in the writer's clock).

    ``age``: seconds from the server receiving that state to the reply (server clock);
    ``stale``: ``age > deadline``; ``latency``: seconds the replan computed; ``plan_id``:
    1, 2, ... per replan (0: no plan yet, ``ready`` is False); ``replan_rate``: achieved
    replans per second; ``state_accepted``: the request's state was stored.
    """

    plan_id: int
    state_time: float
    knot_times: np.ndarray
    knots: np.ndarray
    interpolation: str
    horizon: float
    age: float
    latency: float
    stale: bool
    deadline: float
    replan_rate: float
    nonfinite: int
    state_accepted: bool
    ctrl_low: np.ndarray | None = None
    ctrl_high: np.ndarray | None = None

    @classmethod
    def from_message(cls, m: Any, info: ServeInfo | None = None) -> ServedPlan:
        knots = np.array(m.knots, np.float64).reshape(m.num_knots if m.plan_id else 0, m.nu)
        return cls(plan_id=m.plan_id, state_time=m.state_time,
                   knot_times=np.array(m.knot_times), knots=knots,
                   interpolation=m.interpolation, horizon=m.horizon, age=m.age,
                   latency=m.latency, stale=m.stale, deadline=m.deadline,
                   replan_rate=m.replan_rate, nonfinite=m.nonfinite,
                   state_accepted=m.state_accepted,
                   ctrl_low=None if info is None else info.ctrl_low,
                   ctrl_high=None if info is None else info.ctrl_high)

    @property
    def ready(self) -> bool:
        """Whether there is a plan (the server has finished a replan)."""
        return self.plan_id > 0

    def control(self, t: float | np.ndarray) -> np.ndarray:
        """The controls at time(s) ``t`` (the writer's clock, as ``state_time``): the tape
        evaluated at ``t - state_time`` with its interpolation (zero-order hold, linear or
        natural cubic, :mod:`riskdr_core.spc.spline`; held at the ends outside ``[0, T]``),
        then clipped to the control limits, as the episode executes it. ``(nu,)`` for a
        scalar ``t``, else ``(len(t), nu)``."""
        if not self.ready:
            raise ValueError("no plan yet (plan_id 0): the server has not finished a replan")
        tau = np.atleast_1d(np.asarray(t, np.float64)) - self.state_time
        kind: Any = self.interpolation
        M = spline.basis(self.knots.shape[0], self.horizon, kind, tau)
        u = M @ self.knots
        if self.ctrl_low is not None and self.ctrl_high is not None:
            u = np.clip(u, self.ctrl_low, self.ctrl_high)
        return u[0] if np.ndim(t) == 0 else u


def _state(client_id: str, t: float, qpos: Any, qvel: Any) -> Any:
    return pb.State(client_id=client_id, time=float(t),
                    qpos=np.asarray(qpos, np.float64).reshape(-1).tolist(),
                    qvel=np.asarray(qvel, np.float64).reshape(-1).tolist())


class PlanClient:
    """A client of ``riskdr serve`` at ``address`` (``host:port``).

    Args:
      address: the server's address, as ``riskdr serve`` prints it.
      client_id: this client's name in the server's logs, its request limit and the writer
        lease (default: unique per client object).
      timeout: seconds per unary request.
      connect_timeout: seconds to wait for the server (raises :class:`ServeError`
        ``UNAVAILABLE`` after them).
    """

    def __init__(self, address: str = "127.0.0.1:50051", client_id: str | None = None,
                 timeout: float = 2.0, connect_timeout: float = 10.0) -> None:
        self.address = address
        self.client_id = client_id or f"python-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.timeout = timeout
        self._channel = grpc.insecure_channel(address)
        try:
            grpc.channel_ready_future(self._channel).result(timeout=connect_timeout)
        except grpc.FutureTimeoutError:
            self._channel.close()
            raise ServeError("UNAVAILABLE", f"no riskdr serve answered at {address} within "
                                            f"{connect_timeout:g} s") from None
        self._stub = PlannerStub(self._channel)
        self.info = ServeInfo.from_message(
            self._call(self._stub.GetInfo, pb.InfoRequest(client_id=self.client_id)))

    def _call(self, method: Any, request: Any) -> Any:
        try:
            return method(request, timeout=self.timeout)
        except grpc.RpcError as exc:
            raise _error(exc) from None

    def plan(self) -> ServedPlan:
        """The latest plan (read-only; any number of clients)."""
        reply = self._call(self._stub.GetPlan, pb.PlanRequest(client_id=self.client_id))
        return ServedPlan.from_message(reply, self.info)

    def set_state(self, t: float, qpos: Any, qvel: Any) -> ServedPlan:
        """Send the state at time ``t`` (writer: takes the lease if it is free) and get the
        latest plan (planned from an earlier state)."""
        reply = self._call(self._stub.SetState, _state(self.client_id, t, qpos, qvel))
        return ServedPlan.from_message(reply, self.info)

    def stream(self) -> StateStream:
        """A state stream (writer): :meth:`StateStream.send` one state, get one plan."""
        return StateStream(self)

    def release(self) -> bool:
        """Give the writer lease up; whether this client held it."""
        reply = self._call(self._stub.Release, pb.ReleaseRequest(client_id=self.client_id))
        return bool(reply.released)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> PlanClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class StateStream:
    """A ``StreamState`` call: each :meth:`send` writes one state and reads its reply.

    Closing it ends the stream, which releases the writer lease. A refused state ends the
    stream: :meth:`send` raises :class:`ServeError` with the server's status.
    """

    def __init__(self, client: PlanClient) -> None:
        self.client = client
        self._queue: queue.Queue[Any] = queue.Queue()
        self._replies = client._stub.StreamState(self._requests())
        self._closed = False

    def _requests(self) -> Iterator[Any]:
        while (item := self._queue.get()) is not None:
            yield item

    def send(self, t: float, qpos: Any, qvel: Any) -> ServedPlan:
        """Send the state at time ``t``; the latest plan."""
        if self._closed:
            raise ServeError("CANCELLED", "the stream is closed")
        self._queue.put(_state(self.client.client_id, t, qpos, qvel))
        try:
            reply = next(self._replies)
        except grpc.RpcError as exc:
            self._closed = True
            raise _error(exc) from None
        except StopIteration:
            self._closed = True
            raise ServeError("CANCELLED", "the server ended the stream") from None
        return ServedPlan.from_message(reply, self.client.info)

    def close(self) -> None:
        """End the stream (the server releases the lease)."""
        if not self._closed:
            self._closed = True
            self._queue.put(None)
            try:
                for _ in self._replies:  # the server's end of the call
                    pass
            except grpc.RpcError:
                pass

    def __enter__(self) -> StateStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
