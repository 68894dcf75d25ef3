"""The gRPC transport of ``riskdr serve`` and :class:`PlanServer`, the whole server.

The service is ``riskdr.serve.v1.Planner`` of ``planner.proto`` (shipped next to this
module, :data:`PROTO`). The handlers are registered by hand rather than through the
generated servicer so that every request goes through one deserializer that turns
undecodable bytes into an ``INVALID_ARGUMENT`` reply and one fault line (grpc's own
deserializer failure logs a traceback and answers ``INTERNAL``). Each handler admits the
request against the client's limit, asks the :class:`~riskdr_core.tools.serve.core.PlanBoard`
and answers at once: no handler waits for a replan.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from concurrent import futures
from pathlib import Path
from typing import Any

import grpc
import numpy as np

from riskdr_core.tools.serve import planner_pb2 as pb
from riskdr_core.tools.serve.core import PlanBoard, Reply, RequestError, ServeLimits
from riskdr_core.tools.serve.replan import ReplanLoop, ServedPlanner

PROTO = Path(__file__).with_name("planner.proto")
"""The service definition shipped in the package (``riskdr serve --print-proto``)."""

SERVICE = pb.DESCRIPTOR.services_by_name["Planner"].full_name  # "riskdr.serve.v1.Planner"

SERVER_OPTIONS = (
    ("grpc.so_reuseport", 0),  # a second server on a taken port fails instead of sharing it
    ("grpc.keepalive_time_ms", 10_000),  # ping idle clients: a vanished one is dropped
    ("grpc.keepalive_timeout_ms", 5_000),
)

MAX_STREAMS = 2
"""``StreamState`` calls open at once (the writer's, and one for a writer that reconnects);
each holds a worker thread, so more are refused (``RESOURCE_EXHAUSTED``)."""


class _Undecodable:
    """A request whose bytes did not parse as the method's message."""

    def __init__(self, error: Exception) -> None:
        self.error = f"{type(error).__name__}: {error}".splitlines()[0][:200]


def _parser(message: Any) -> Callable[[bytes], Any]:
    def parse(data: bytes) -> Any:
        try:
            return message.FromString(data)
        except Exception as exc:  # DecodeError and friends: answered, not raised
            return _Undecodable(exc)

    return parse


def _cancelled(context: grpc.ServicerContext, wait: float = 0.2) -> bool:
    """Whether the call was cancelled. A cancellation (the client went away) can end the
    request iterator as a closed stream does, just before grpc marks the call inactive:
    give it ``wait`` seconds to show (a stream that ended normally pays them once)."""
    end = time.monotonic() + wait
    while context.is_active():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def _code(name: str) -> grpc.StatusCode:
    return grpc.StatusCode[name]


class PlannerService:
    """The RPC handlers over a board (``info``: the :class:`pb.Info` reply)."""

    def __init__(self, board: PlanBoard, info: Any) -> None:
        self.board, self.info = board, info
        self.stopping = False  # set while the server shuts down: open streams end then
        self._streams = 0
        self._streams_lock = threading.Lock()

    # ------------------------------------------------------------------ helpers
    def _client(self, request: Any, context: grpc.ServicerContext) -> str:
        cid = "" if isinstance(request, _Undecodable) else request.client_id
        return cid or context.peer()

    def _refuse(self, client: str, rpc: str, fault: RequestError,
                context: grpc.ServicerContext, logged: bool = True) -> None:
        if logged:
            self.board.fault(client, rpc, fault)
        context.abort(_code(fault.code), fault.message)  # raises

    def _check(self, request: Any, rpc: str, context: grpc.ServicerContext) -> str:
        client = self._client(request, context)
        try:
            self.board.admit(client, rpc)
        except RequestError as fault:  # admit logged it (once per flood)
            self._refuse(client, rpc, fault, context, logged=False)
        if isinstance(request, _Undecodable):
            fault = RequestError("INVALID_ARGUMENT", f"undecodable message ({request.error})")
            self._refuse(client, rpc, fault, context)
        return client

    def plan_message(self, reply: Reply, accepted: bool = False) -> Any:
        """The ``Plan`` message of a board reply."""
        info, plan = self.info, reply.plan
        msg = pb.Plan(deadline=info.deadline, replan_rate=reply.rate, num_knots=info.num_knots,
                      nu=info.nu, interpolation=info.interpolation, horizon=info.horizon,
                      state_accepted=accepted)
        if plan is not None:
            msg.plan_id = plan.plan_id
            msg.state_time = plan.state.time
            msg.knot_times.extend(info.knot_times)
            msg.knots.extend(np.asarray(plan.knots, np.float64).reshape(-1).tolist())
            msg.age, msg.latency, msg.stale = reply.age, plan.latency, reply.stale
            msg.nonfinite = plan.nonfinite
        return msg

    def _submit(self, client: str, request: Any, rpc: str,
                context: grpc.ServicerContext) -> None:
        try:
            self.board.submit(client, request.time, request.qpos, request.qvel)
        except RequestError as fault:
            self._refuse(client, rpc, fault, context)

    # ------------------------------------------------------------------ the RPCs
    def GetInfo(self, request: Any, context: grpc.ServicerContext) -> Any:  # noqa: N802
        self._check(request, "GetInfo", context)
        return self.info

    def GetPlan(self, request: Any, context: grpc.ServicerContext) -> Any:  # noqa: N802
        self._check(request, "GetPlan", context)
        return self.plan_message(self.board.reply())

    def SetState(self, request: Any, context: grpc.ServicerContext) -> Any:  # noqa: N802
        client = self._check(request, "SetState", context)
        self._submit(client, request, "SetState", context)
        return self.plan_message(self.board.reply(), accepted=True)

    def Release(self, request: Any, context: grpc.ServicerContext) -> Any:  # noqa: N802
        client = self._check(request, "Release", context)
        return pb.ReleaseReply(released=self.board.release(client))

    def StreamState(self, requests: Iterator[Any],  # noqa: N802
                    context: grpc.ServicerContext) -> Iterator[Any]:
        client: str | None = None
        ended, gone = "ended its stream", False
        with self._streams_lock:
            full = self._streams >= MAX_STREAMS
            if not full:
                self._streams += 1
        if full:
            self._refuse(context.peer(), "StreamState", RequestError(
                "RESOURCE_EXHAUSTED", f"{MAX_STREAMS} state streams are open already: close "
                                      "one, or send states with SetState"), context)
        try:
            try:
                for request in requests:
                    client = self._check(request, "StreamState", context)
                    try:
                        self.board.submit(client, request.time, request.qpos, request.qvel)
                    except RequestError as fault:  # the stream is dropped with its status
                        ended = "was dropped after a refused state"
                        self._refuse(client, "StreamState", fault, context)
                    yield self.plan_message(self.board.reply(), accepted=True)
            except grpc.RpcError:  # the client went away while the server waited for it
                gone = True
            except GeneratorExit:  # ... or while the server sent it a plan
                gone = True
                raise
            finally:  # a cancelled call may also end the requests as if it were closed
                gone = gone or _cancelled(context)
                if gone and not self.stopping:
                    ended = "disconnected mid-stream"
                    self.board.fault(client or context.peer(), "StreamState",
                                     RequestError("CANCELLED", "disconnected mid-stream"))
        finally:
            with self._streams_lock:
                self._streams -= 1
            if client is not None:
                self.board.release(client, ended)

    def handler(self) -> grpc.GenericRpcHandler:
        """The service's handlers, for ``grpc.Server.add_generic_rpc_handlers``."""
        unary, stream = grpc.unary_unary_rpc_method_handler, grpc.stream_stream_rpc_method_handler
        plan = pb.Plan.SerializeToString
        return grpc.method_handlers_generic_handler(SERVICE, {
            "GetInfo": unary(self.GetInfo, _parser(pb.InfoRequest), pb.Info.SerializeToString),
            "GetPlan": unary(self.GetPlan, _parser(pb.PlanRequest), plan),
            "SetState": unary(self.SetState, _parser(pb.State), plan),
            "StreamState": stream(self.StreamState, _parser(pb.State), plan),
            "Release": unary(self.Release, _parser(pb.ReleaseRequest),
                             pb.ReleaseReply.SerializeToString),
        })


def info_message(planner: ServedPlanner, limits: ServeLimits, period: float) -> Any:
    """The ``Info`` reply of a served planner."""
    from riskdr_core import __version__

    run, spec = planner.run, planner.planner.spec
    cfg = run.config
    return pb.Info(
        task=run.task.name, risk=cfg.risk.name, algorithm=cfg.algorithm.name,
        backend=run.backend.name, domains=run.episode_spec.num_domains,
        samples=spec.num_samples, nq=planner.nq, nv=planner.nv, nu=planner.nu,
        num_knots=spec.num_knots, horizon=spec.horizon, interpolation=spec.interpolation,
        knot_times=planner.knot_times.tolist(),
        ctrl_low=np.asarray(planner.planner.ctrl_low, np.float64).tolist(),
        ctrl_high=np.asarray(planner.planner.ctrl_high, np.float64).tolist(),
        replan_period=period, deadline=limits.deadline, lease=limits.lease,
        max_requests=limits.max_requests, version=__version__)


class PlanServer:
    """``riskdr serve`` as a library: the planner of a resolved run behind gRPC.

    ``start()`` builds the planner (unless ``planner``, a
    :class:`~riskdr_core.tools.serve.replan.ServedPlanner` of ``run``, is given), compiles
    it (one replan from the seed's initial state), starts the replan loop and the gRPC
    server; ``address`` is then ``host:port`` (port 0: a free one); ``stop()`` ends both.
    ``period``: target seconds between replans (default: the run's
    ``episode.replan_period``).
    """

    def __init__(self, run: Any, host: str = "127.0.0.1", port: int = 50051,
                 limits: ServeLimits | None = None, period: float | None = None,
                 workers: int = 8, log: Callable[[str], None] = print,
                 planner: ServedPlanner | None = None) -> None:
        self.run, self.host, self.port = run, host, port
        self.limits = limits or ServeLimits()
        self.period = float(period or run.episode_spec.replan_period)
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"the replan period must be positive, got {self.period}")
        self.workers, self.log = workers, log
        self.compile_s = math.nan
        self.planner: ServedPlanner | None = planner
        self.board: PlanBoard | None = None
        self.loop: ReplanLoop | None = None
        self.service: PlannerService | None = None
        self._server: grpc.Server | None = None

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def start(self) -> PlanServer:
        from riskdr_core.validation import check_port

        check_port(self.port)  # gRPC would take it modulo 65536
        planner = self.planner = self.planner or ServedPlanner(self.run)
        self.board = PlanBoard(planner.nq, planner.nv, self.limits, log=self.log)
        service = self.service = PlannerService(self.board,
                                                info_message(planner, self.limits, self.period))
        server = grpc.server(futures.ThreadPoolExecutor(max_workers=self.workers,
                                                        thread_name_prefix="riskdr-rpc"),
                             maximum_concurrent_rpcs=4 * self.workers, options=SERVER_OPTIONS)
        server.add_generic_rpc_handlers((service.handler(),))
        try:
            bound = server.add_insecure_port(f"{self.host}:{self.port}")
        except RuntimeError as exc:
            bound, why = 0, f" ({exc})"
        else:
            why = ""
        if not bound:
            from riskdr_core.errors import ConfigError

            raise ConfigError(f"cannot listen on {self.host}:{self.port}{why}: the port is "
                              "taken or the address is not local (--port 0 picks a free port)")
        try:  # the port is ours: compile, then serve
            self.compile_s = planner.warm_up()
            self.loop = ReplanLoop(planner, self.board, self.period, log=self.log).start()
            server.start()
        except BaseException:
            server.stop(0)
            if self.loop is not None:
                self.loop.stop()
            raise
        self.port, self._server = bound, server
        return self

    def stop(self, grace: float = 0.5) -> None:
        """Stop serving (open streams end) and stop the replan loop."""
        if self._server is not None:
            if self.service is not None:
                self.service.stopping = True
            self._server.stop(grace).wait(grace + 5.0)
            self._server = None
        if self.loop is not None:
            self.loop.stop()

    def status_line(self) -> str:
        """One line: achieved replan rate, replan latency and plan age, clients, faults."""
        assert self.board is not None and self.loop is not None
        s = self.board.stats()

        def ms(d: dict[str, float]) -> str:
            return "-" if math.isnan(d["p50"]) else f"{d['p50'] * 1e3:.1f}/{d['p95'] * 1e3:.1f}"

        faults = sum(s["faults"].values())
        writer = repr(s["writer"]) if s["writer"] else "none"
        wait = "" if s["states"] else " (waiting for a first state)"
        if not self.loop.running:  # it ended on an error outside a replan: say so
            wait += " (THE REPLAN LOOP HAS STOPPED)"
        return (f"rate {s['rate']:.1f} Hz (target {1 / self.period:.0f}){wait} | replan "
                f"{ms(s['latency'])} ms p50/p95 | age {ms(s['age'])} ms | plans {s['plans']} "
                f"| writer {writer} | readers {s['readers']} | faults {faults} | overruns "
                f"{self.loop.overruns}")
