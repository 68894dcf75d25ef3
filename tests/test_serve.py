"""``riskdr serve``: the plan board (lease, stale and malformed states, age and deadline,
request limits), the served planner against the lock-step episode, the gRPC server and its
Python client in-process, and the real CLI driving a MuJoCo plant in real time."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

grpc = pytest.importorskip("grpc")

import riskdr_core as rd  # noqa: E402
from riskdr_core.spc import spline  # noqa: E402
from riskdr_core.tools.serve import core  # noqa: E402
from riskdr_core.tools.serve.core import PlanBoard, RequestError, ServeLimits  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "riskdr_core.cli.main"]
PLANT = ROOT / "examples" / "serve_plant.py"
SMALL = ["planner.horizon=0.1", "backend.name=mujoco"]


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _board(**limits):
    clock, lines = Clock(), []
    board = PlanBoard(3, 2, ServeLimits(**limits), clock=clock, log=lines.append)
    return board, clock, lines


def _refused(fn, *args):
    with pytest.raises(RequestError) as err:
        fn(*args)
    assert "\n" not in err.value.message
    return err.value.code, err.value.message


# ------------------------------------------------------------------------- the plan board
def test_the_first_valid_writer_holds_the_lease_until_it_lapses_or_is_released():
    board, clock, lines = _board(lease=1.0)
    assert _refused(board.submit, "a", 0.0, [0, 0], [0, 0])[0] == "INVALID_ARGUMENT"
    assert board.writer is None  # a malformed state takes no lease
    board.submit("a", 0.0, [0, 0, 0], [0, 0])
    assert board.writer == "a"
    clock.t = 0.5
    code, msg = _refused(board.submit, "b", 1.0, [0, 0, 0], [0, 0])
    assert code == "FAILED_PRECONDITION" and "'a'" in msg
    board.submit("a", 0.01, [1, 0, 0], [0, 0])
    clock.t = 1.4  # 0.9 s after a's last state: still held
    assert _refused(board.submit, "b", 1.0, [0, 0, 0], [0, 0])[0] == "FAILED_PRECONDITION"
    clock.t = 1.6  # lapsed: b takes it, and its clock may start anew
    s = board.submit("b", -5.0, [0, 0, 0], [0, 0])
    assert board.writer == "b" and s.epoch == 2 and s.seq == 3
    assert any("lapsed" in line for line in lines)
    assert not board.release("a") and board.release("b", "ended its stream")
    assert board.writer is None and "ended its stream" in lines[-1]
    assert board.submit("c", -10.0, [0, 0, 0], [0, 0]).epoch == 3


@pytest.mark.parametrize("t, qpos, qvel, what", [
    (0.0, [0, 0], [0, 0], "qpos has 2 values"),
    (0.0, [0, 0, 0, 0], [0, 0], "qpos has 4 values"),
    (0.0, [0, 0, 0], [0], "qvel has 1 values"),
    (0.0, [[0, 0, 0]], [0, 0], "qpos has shape"),
    (0.0, [0, math.nan, 0], [0, 0], "qpos[1] = nan"),
    (0.0, [0, 0, 0], [math.inf, 0], "qvel[0] = inf"),
    (0.0, [0, 0, 1e12], [0, 0], "below 1e+10"),
    (0.0, ["a", 0, 0], [0, 0], "not a list of numbers"),
    (math.nan, [0, 0, 0], [0, 0], "time = nan"),
    ("soon", [0, 0, 0], [0, 0], "time: not a number"),
])
def test_malformed_states_are_refused_in_one_line(t, qpos, qvel, what):
    board, _, _ = _board()
    code, msg = _refused(board.submit, "a", t, qpos, qvel)
    assert code == "INVALID_ARGUMENT" and what in msg
    assert board.wait_state(0.0) is None


def test_stale_states_are_refused():
    board, _, _ = _board()
    board.submit("a", 2.0, [0, 0, 0], [0, 0])
    for t in (2.0, 1.5):
        code, msg = _refused(board.submit, "a", t, [0, 0, 0], [0, 0])
        assert code == "OUT_OF_RANGE" and "not after the last accepted 2.000000" in msg
    assert board.wait_state(0.0).time == 2.0


def test_plan_age_and_deadline_flag():
    board, clock, _ = _board(deadline=0.1)
    assert board.reply().plan is None
    clock.t = 10.0
    state = board.submit("a", 0.5, [0, 0, 0], [0, 0])
    clock.t = 10.02
    board.publish(np.ones((4, 2)), state, latency=0.02)
    clock.t = 10.05
    r = board.reply()
    assert r.plan.plan_id == 1 and r.plan.state.time == 0.5
    assert r.age == pytest.approx(0.05) and not r.stale
    clock.t = 10.2  # no newer state: the plan grows old
    r = board.reply()
    assert r.age == pytest.approx(0.2) and r.stale
    clock.t = 10.21
    board.publish(np.zeros((4, 2)), board.submit("a", 0.7, [0, 0, 0], [0, 0]), 0.01)
    clock.t = 10.22
    r = board.reply()
    assert r.plan.plan_id == 2 and r.age == pytest.approx(0.01) and not r.stale
    assert board.stats()["age"]["max"] == pytest.approx(0.2)


def test_a_flooding_client_is_refused_and_logged_once():
    board, clock, lines = _board(max_requests=10)
    for _ in range(10):
        board.admit("f", "GetPlan")
    for _ in range(5):
        code, msg = _refused(board.admit, "f", "GetPlan")
        assert code == "RESOURCE_EXHAUSTED" and "10 requests/s" in msg
    board.admit("other", "GetPlan")  # the limit is per client
    assert len([x for x in lines if "RESOURCE_EXHAUSTED" in x]) == 1
    clock.t = 0.5  # five tokens back
    for _ in range(5):
        board.admit("f", "GetPlan")
    assert _refused(board.admit, "f")[0] == "RESOURCE_EXHAUSTED"
    assert len([x for x in lines if "RESOURCE_EXHAUSTED" in x]) == 1  # the same flood
    clock.t = 2.0  # quiet for a second: a new flood is a new line
    for _ in range(10):
        board.admit("f")
    _refused(board.admit, "f")
    assert len([x for x in lines if "RESOURCE_EXHAUSTED" in x]) == 2
    assert board.faults["RESOURCE_EXHAUSTED"] == 7
    assert _refused(board.admit, "x" * 200)[0] == "INVALID_ARGUMENT"


def test_fault_lines_are_capped_per_second():
    board, clock, lines = _board()
    for i in range(core.MAX_FAULT_LINES + 5):
        board.fault("c", "SetState", RequestError("INVALID_ARGUMENT", f"bad {i}"))
    assert len(lines) == core.MAX_FAULT_LINES
    clock.t = 1.5
    board.fault("c", "SetState", RequestError("INVALID_ARGUMENT", "late"))
    assert "late (5 more faults were not logged)" in lines[-1]
    assert board.faults["INVALID_ARGUMENT"] == core.MAX_FAULT_LINES + 6


def test_replan_rate_counts_recent_plans():
    board, clock, _ = _board()
    state = board.submit("a", 0.0, [0, 0, 0], [0, 0])
    board.publish(np.zeros((1, 1)), state, 0.01)
    clock.t = 0.01
    assert board.reply().rate == 0.0  # one plan: no rate yet
    for i in range(1, 41):
        clock.t = i * 0.05  # 20 Hz for 2 s
        board.publish(np.zeros((1, 1)), state, 0.01)
    assert board.reply().rate == pytest.approx(20.0)
    clock.t = 3.0  # nothing for a second: the rate decays
    assert board.reply().rate == pytest.approx(40 / 3.0)
    clock.t = 7.1  # nothing for 5 s
    assert board.reply().rate == 0.0 and board.stats()["rate"] == 0.0


def test_limits_are_checked():
    for bad in ({"deadline": 0}, {"lease": -1}, {"max_requests": math.nan}):
        with pytest.raises(ValueError):
            ServeLimits(**bad)


# ------------------------------------------------------------------ the served planner
def _resolved(*overrides, **flags):
    from riskdr_core.experiment.runner import check_config, load_config

    base = {"task.name": "pusht", "risk.name": "min", "episode.domains": 2,
            "planner.samples": 8}
    return check_config(load_config(None, [*SMALL, *overrides], {**base, **flags}))


@pytest.fixture(scope="module")
def served_planner():
    from riskdr_core.tools.serve.replan import ServedPlanner

    planner = ServedPlanner(_resolved())
    planner.warm_up()
    return planner


def test_states_one_period_apart_replan_the_lock_step_episode(served_planner):
    """Fed the lock-step episode's states with one replan period between them, the served
    planner chooses the episode's tapes bit for bit (one replan loop, one key schedule)."""
    import jax

    from riskdr_core.tools.serve.replan import ServedPlanner

    run = _resolved("planner.horizon=0.5", "seed=3")  # a state where the plans push
    served = ServedPlanner(run)
    episode = served.episode  # the lock-step episode of the same run and planner
    params = episode.planner.default_params()
    setup = episode.setup(jax.random.PRNGKey(run.config.seed))
    carry = episode.init_carry(setup, params)
    period = episode.spec.replan_period
    low, high = episode.planner.ctrl_low, episode.planner.ctrl_high
    moved = 0.0
    for i in range(5):
        qpos, qvel = episode.executed_state(carry)
        carry, record = episode.chunk(carry, params, setup)
        knots, _ = served.replan(qpos, qvel, None if i == 0 else period)
        np.testing.assert_array_equal(np.clip(knots[0], low, high).astype(np.float32),
                                      np.asarray(record.ctrl))
        moved += float(np.abs(record.ctrl).sum())
    assert moved > 0  # not only the initial all-zero tape


_JITTED_CHILD = """
import json, sys
import jax, numpy as np
from riskdr_core.experiment.runner import check_config, load_config
from riskdr_core.tools.serve.replan import ServedPlanner

cfg = load_config(None, ["planner.horizon=0.5", "seed=3", "backend.name=mjx"],
                  {"task.name": "pusht", "risk.name": "min", "episode.domains": 2,
                   "planner.samples": 8})
served = ServedPlanner(check_config(cfg))
episode = served.episode
assert served.jittable and episode.jittable
params = episode.planner.default_params()
setup = episode.setup(jax.random.PRNGKey(3))
carry = episode.init_carry(setup, params)
chunk = jax.jit(episode.chunk)
low, high = episode.planner.ctrl_low, episode.planner.ctrl_high
out = []
for i in range(5):
    qpos, qvel = episode.executed_state(carry)
    carry, record = chunk(carry, params, setup)
    knots, _ = served.replan(np.asarray(qpos), np.asarray(qvel), None if i == 0 else 0.02)
    out.append([np.clip(knots[0], low, high).tolist(), np.asarray(record.ctrl).tolist()])
print("RESULT" + json.dumps(out))
"""


@pytest.mark.slow
def test_a_jittable_backend_replans_the_lock_step_episode_too():
    """The same on ``mjx``: the served planner's jitted replan (``Planner.step`` with the
    backend's rollout) chooses the jitted episode's tapes (one XLA compile each, unoptimized
    to keep the test short; float32 round-off apart)."""
    env = {**os.environ, "XLA_FLAGS": "--xla_backend_optimization_level=0 "
                                      "--xla_llvm_disable_expensive_passes=true"}
    proc = subprocess.run([sys.executable, "-c", _JITTED_CHILD], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-4000:]
    import json

    pairs = np.array(json.loads(proc.stdout.split("RESULT")[-1]))  # (5, 2, nu)
    np.testing.assert_allclose(pairs[:, 0], pairs[:, 1], atol=1e-5)
    assert np.abs(pairs[:, 1]).sum() > 0


def test_warm_up_leaves_the_plan_and_key_as_they_were(served_planner):
    state, key = served_planner.state, served_planner.key
    assert served_planner.warm_up() > 0
    assert served_planner.state is state and served_planner.key is key


# ------------------------------------------------------------- the server, in-process
@pytest.fixture
def server(served_planner):
    from riskdr_core.tools.serve.server import PlanServer

    lines: list[str] = []
    srv = PlanServer(served_planner.run, port=0, limits=ServeLimits(lease=0.5),
                     period=0.02, log=lines.append, planner=served_planner).start()
    srv.lines = lines
    yield srv
    srv.stop()


def _ready(client, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        plan = client.plan()
        if plan.ready:
            return plan
        time.sleep(0.01)
    raise AssertionError("no plan within the timeout")


def test_a_writer_and_readers_get_the_latest_plan(server):
    info_n = server.planner.planner.spec.num_knots
    with rd.PlanClient(server.address, client_id="writer") as w, \
            rd.PlanClient(server.address, client_id="reader") as r:
        assert (w.info.nq, w.info.nv, w.info.nu) == (server.planner.nq, server.planner.nv, 2)
        assert w.info.num_knots == info_n and w.info.task == "pusht" and w.info.risk == "min"
        assert not r.plan().ready
        qpos, qvel = server.planner.initial_state
        reply = w.set_state(3.0, qpos, qvel)
        assert reply.state_accepted
        plan = _ready(r)
        assert plan.state_time == 3.0 and plan.knots.shape == (info_n, 2)
        np.testing.assert_allclose(plan.knot_times, w.info.knot_times)
        assert 0 <= plan.age < 30 and plan.latency > 0 and plan.deadline == 0.1
        # the tape at the current time: the spline of its knots, clipped to the limits
        times = 3.0 + np.array([0.0, 0.013, 0.05, 0.2])
        M = spline.basis(info_n, plan.horizon, plan.interpolation, times - 3.0)
        want = np.clip(M @ plan.knots, w.info.ctrl_low, w.info.ctrl_high)
        np.testing.assert_allclose(plan.control(times), want)
        np.testing.assert_allclose(plan.control(3.013), want[1])
        # readers cannot write; the writer's stale state is refused; the loop goes on
        with pytest.raises(rd.ServeError) as err:
            r.set_state(4.0, qpos, qvel)
        assert err.value.code == "FAILED_PRECONDITION" and "'writer'" in err.value.message
        with pytest.raises(rd.ServeError) as err:
            w.set_state(2.0, qpos, qvel)
        assert err.value.code == "OUT_OF_RANGE"
        first = plan.plan_id
        end = time.monotonic() + 30
        while r.plan().plan_id < first + 3 and time.monotonic() < end:
            time.sleep(0.01)
        assert r.plan().plan_id >= first + 3
        assert w.release() and not w.release()
        assert r.set_state(0.0, qpos, qvel).state_accepted  # the lease was free
    assert any("fault: client 'reader' SetState: FAILED_PRECONDITION" in x
               for x in server.lines)
    assert "rate" in server.status_line()


def test_undecodable_bytes_and_dropped_streams(server):
    channel = grpc.insecure_channel(server.address)
    raw = channel.unary_unary("/riskdr.serve.v1.Planner/SetState")
    for junk in (b"\xff\xff\xff", b"\x12\x03abc", b"\x1a\x02\x01"):
        with pytest.raises(grpc.RpcError) as err:
            raw(junk, timeout=5)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "\n" not in err.value.details()
    qpos, qvel = server.planner.initial_state
    with rd.PlanClient(server.address, client_id="streamer") as c:
        stream = c.stream()
        assert stream.send(1.0, qpos, qvel).state_accepted
        assert server.board.writer == "streamer"
        stream._replies.cancel()  # the client goes away mid-stream
        end = time.monotonic() + 10
        gone = "writer 'streamer': disconnected mid-stream; the writer lease is free"
        while gone not in server.lines and time.monotonic() < end:
            time.sleep(0.01)
        assert gone in server.lines, server.lines
        with c.stream() as s2:  # a malformed state in a stream drops the stream
            with pytest.raises(rd.ServeError) as err:
                s2.send(2.0, qpos[:-1], qvel)
            assert err.value.code == "INVALID_ARGUMENT"
    channel.close()
    lines = "\n".join(server.lines)
    assert "undecodable message" in lines and "disconnected mid-stream" in lines, lines
    assert "fault: client 'streamer' StreamState: INVALID_ARGUMENT: qpos has" in lines


def test_a_taken_port_and_a_third_stream_are_refused(server):
    from riskdr_core.errors import ConfigError
    from riskdr_core.tools.serve.server import MAX_STREAMS, PlanServer

    with pytest.raises(ConfigError, match=f"cannot listen on 127.0.0.1:{server.port}"):
        PlanServer(server.run, port=server.port, planner=server.planner).start()
    for port in (70000, -1):  # gRPC would listen on 70000 % 65536 without a word
        with pytest.raises(ConfigError, match=f"--port {port}: a port is 0-65535"):
            PlanServer(server.run, port=port, planner=server.planner).start()
    qpos, qvel = server.planner.initial_state
    clients = [rd.PlanClient(server.address, client_id=f"c{i}") for i in range(3)]
    writer = clients[0].stream()
    assert writer.send(1.0, qpos, qvel).state_accepted
    idle = [clients[1].stream() for _ in range(MAX_STREAMS - 1)]  # open, silent
    time.sleep(0.5)
    extra = clients[2].stream()
    with pytest.raises(rd.ServeError) as err:
        extra.send(2.0, qpos, qvel)
    assert err.value.code == "RESOURCE_EXHAUSTED" and "streams are open" in err.value.message
    for st in idle:
        st.close()
    time.sleep(0.5)
    assert writer.send(1.1, qpos, qvel).state_accepted  # keeps the lease (0.5 s here)
    with pytest.raises(rd.ServeError) as err:  # a free slot: now only the lease refuses it
        clients[2].stream().send(2.0, qpos, qvel)
    assert err.value.code == "FAILED_PRECONDITION"
    writer.close()
    for c in clients:
        c.close()


def test_the_core_and_the_cli_import_no_grpc():
    code = ("import sys, riskdr_core, riskdr_core.cli.main, riskdr_core.tools.serve, "
            "riskdr_core.tools.serve.core; print('grpc' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_print_proto_prints_the_shipped_file(cli_main):
    from riskdr_core.tools.serve.server import PROTO

    code, out, _ = cli_main(["serve", "--print-proto"])
    assert code == 0 and out == PROTO.read_text()
    code, _, err = cli_main(["serve", "--rate", "0"])
    assert code == 2 and err.strip() == "error: --rate must be positive, got 0.0"


def test_the_generated_code_is_current(tmp_path):
    """planner_pb2*.py are what grpcio-tools makes of planner.proto (regenerate them as the
    proto's header says)."""
    protoc = pytest.importorskip("grpc_tools.protoc")
    rel = "riskdr_core/tools/serve/planner.proto"
    dest = tmp_path / Path(rel).parent
    dest.mkdir(parents=True)
    (dest / "planner.proto").write_text((ROOT / rel).read_text())
    assert protoc.main(["protoc", f"-I{tmp_path}", f"--python_out={tmp_path}",
                        f"--grpc_python_out={tmp_path}", str(tmp_path / rel)]) == 0
    for name in ("planner_pb2.py", "planner_pb2_grpc.py"):
        assert (dest / name).read_text() == (ROOT / Path(rel).parent / name).read_text(), name


# ------------------------------------------------------------------- the done-when test
class _Lines:
    """A process's output, read line by line in a thread (so no pipe fills up)."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float, proc=None) -> re.Match:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in list(self.lines):
                if m := re.search(pattern, line):
                    return m
            if proc is not None and proc.poll() is not None:
                time.sleep(0.5)  # the last lines
                break
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} within {timeout} s:\n" + "\n".join(self.lines))

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


def _popen(cmd):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def _plant(address, client_id, seconds, json_path=None):
    cmd = [sys.executable, str(PLANT), "--address", address, "--client-id", client_id,
           "--seconds", str(seconds), "--send-period", "0.02", "--seed", "3"]
    return _popen(cmd + (["--json", str(json_path)] if json_path else []))


def _malformed(address) -> int:
    """Malformed and stale states and refused writes from this process; their count."""
    refused = 0
    with rd.PlanClient(address, client_id="tester") as c:
        nq, nv = c.info.nq, c.info.nv
        q, v = np.zeros(nq), np.zeros(nv)
        bad = [(0.0, q[:-1], v), (0.0, np.zeros(nq + 3), v), (0.0, q, np.zeros(nv + 1)),
               (0.0, np.r_[q[:-1], np.nan], v), (0.0, q, np.r_[v[:-1], np.inf]),
               (math.nan, q, v), (0.0, np.r_[q[:-1], 1e12], v), (0.0, [], [])]
        for state in bad:
            with pytest.raises(rd.ServeError) as err:
                c.set_state(*state)
            assert err.value.code == "INVALID_ARGUMENT", err.value
            refused += 1
        channel = grpc.insecure_channel(address)
        path = "/riskdr.serve.v1.Planner/"
        for method, junk in (("SetState", b"\xff\xfe\xfd"), ("GetPlan", b"\x0a\xff"),
                             ("SetState", b"\x12\x03abc")):
            with pytest.raises(grpc.RpcError) as err:
                channel.unary_unary(path + method)(junk, timeout=10)
            assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            refused += 1
        with pytest.raises(grpc.RpcError) as err:  # in a stream: the stream is dropped
            list(channel.stream_stream(path + "StreamState")(iter([b"\x08"]), timeout=10))
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        refused += 1
        channel.close()
        assert c.set_state(100.0, q, v).state_accepted  # the lease was free: stale next
        for t in (100.0, 99.0):
            with pytest.raises(rd.ServeError) as err:
                c.set_state(t, q, v)
            assert err.value.code == "OUT_OF_RANGE"
            refused += 1
        with rd.PlanClient(address, client_id="other") as other:
            with pytest.raises(rd.ServeError) as err:
                other.set_state(101.0, q, v)
            assert err.value.code == "FAILED_PRECONDITION"
        assert c.release()
    return refused


def _flood(address, seconds=10.0) -> int:
    """Requests as fast as this process sends them, until the server refuses one."""
    with rd.PlanClient(address, client_id="flood") as c:
        end, sent = time.monotonic() + seconds, 0
        while time.monotonic() < end:
            try:
                c.plan()
                sent += 1
            except rd.ServeError as exc:
                assert exc.code == "RESOURCE_EXHAUSTED"
                return sent
    raise AssertionError(f"{sent} requests in {seconds} s and none refused")


@pytest.mark.slow
def test_serve_drives_a_plant_in_real_time_and_survives_faults(tmp_path):
    """`riskdr serve` in its own process; a MuJoCo plant in another streams its state and
    applies the served plan in real time; a client killed mid-stream, 12 malformed and 2
    stale states, a refused writer and a flood leave it replanning; Ctrl-C stops it without
    a traceback."""
    server = _popen([*CLI, "serve", "--task", "pusht", "--risk", "min", "--domains", "4",
                     "--samples", "16", "--backend", "mujoco", "--seed", "3", "--port", "0",
                     "--report-every", "1", "--max-requests", "100", "--lease", "1"])
    out, err = _Lines(server.stdout), _Lines(server.stderr)
    try:
        address = out.wait_for(r"listening on (\S+)", 600, server).group(1)
        doomed = _plant(address, "doomed", 120)  # killed mid-stream
        doomed_out = _Lines(doomed.stdout)
        doomed_out.wait_for("first plan", 300, doomed)
        time.sleep(0.5)
        doomed.kill()
        doomed.wait(30)
        err.wait_for("'doomed' StreamState: CANCELLED: disconnected mid-stream", 30)
        err.wait_for("writer 'doomed': disconnected mid-stream; the writer lease is free", 30)
        assert _malformed(address) >= 10
        assert _flood(address) > 50
        err.wait_for("'flood' GetPlan: RESOURCE_EXHAUSTED", 10)

        plant = _plant(address, "plant", 4.0, tmp_path / "plant.json")
        with rd.PlanClient(address, client_id="reader") as reader:  # read-only, meanwhile
            seen = set()
            while plant.poll() is None:
                seen.add(reader.plan().plan_id)
                time.sleep(0.05)
        plant_out = _Lines(plant.stdout), _Lines(plant.stderr)
        plant.wait(10)
        time.sleep(0.2)
        assert plant.returncode == 0, plant_out[1].text[-3000:]
        import json

        res = json.loads((tmp_path / "plant.json").read_text())
        print(res)  # shown with -s or on failure
        # the replan rate the plant saw (plan ids per wall-clock second), a modest floor
        assert res["replan_rate"] > 5.0, res
        assert res["plans_seen"] >= 10 and res["last_plan"] > res["first_plan"], res
        assert res["age_p50"] < 0.5 and res["plan_behind_p50"] < 0.5, res
        assert res["ctrl_abs_mean"] > 0, res  # the plan's controls were applied
        assert len(seen) >= 5
        rates = [float(m.group(1)) for line in out.lines
                 if (m := re.match(r"rate ([\d.]+) Hz", line))]
        assert rates and max(rates) > 5.0, out.text
        faults = [x for x in err.lines if x.startswith("fault: ")]
        assert len(faults) >= 17, err.text  # each fault logged once (the flood once)
    finally:
        if server.poll() is None:
            server.send_signal(signal.SIGINT)
        try:
            server.wait(60)
        except subprocess.TimeoutExpired:
            server.kill()
            raise
    time.sleep(0.2)
    assert server.returncode in (0, 130), err.text[-3000:]
    assert "Traceback" not in err.text, err.text[-3000:]
    assert out.lines[-1].startswith("riskdr serve: stopped"), out.text[-2000:]
    print(out.text, err.text, sep="\n")
