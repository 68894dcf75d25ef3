"""MuJoCo Warp rollouts as one JAX FFI call, the whole horizon in one CUDA graph.

Imported only by the ``warp`` backend (it needs ``warp-lang`` and ``mujoco-warp``).

The FFI call is *per world*: every input has a leading world axis ``W`` and world ``w``
depends only on row ``w`` of each input, so ``vmap`` (over seeds, cells, ...) folds into
the world axis (warp's ``broadcast_all`` method collapses leading batch dims):

* ``theta (W, P)`` float32: the randomized model fields of each world, packed (see
  :class:`WarpEngine.pack`),
* ``qpos0 (W, nq)``, ``qvel0 (W, nv)``: the start state, with zero activation, warm start
  and time, exactly like ``mjx.make_data(model).replace(qpos=..., qvel=...)``,
* ``ctrl (W, H, nu)``: the controls,

and it returns the states *before* each step plus the last: ``qpos (W, H + 1, nq)``,
``qvel (W, H + 1, nv)``. Costs are computed by the caller, in JAX.

For each world count ``W`` and horizon ``H`` the engine keeps its own ``mujoco_warp``
model (randomized fields with a batch of ``W``), data and staging buffers; on CUDA the
steps of a rollout are run once (which loads every kernel) and then captured into one CUDA
graph that later calls replay between two batched copies. With ``streams = N`` the ``W``
worlds are split into ``N`` groups, each with its own model, data and graph, replayed
concurrently on their own CUDA streams (fork from and join back to JAX's stream).

A step is a chain of ~60 tiny kernels plus the solver loop, bound by the latency of each
kernel node, not by the GPU's width. With ``prune`` the kernels that provably do nothing
for the model (e.g. the gravity-compensation force when no body has gravcomp, the
activation update when ``na = 0``) are not launched (:func:`prunable_kernels`), nor the
memsets of arrays that nothing writes any more (:func:`prunable_zeroes`); the states are
bit-identical. With ``fused_solver`` the constraint solver — MuJoCo Warp's ~50 launches per
step — is one kernel with one thread per world (:mod:`riskdr_backends.warp_solver`; the
same Newton method, results equal to the solver's tolerance), where the model allows it;
with ``fused_contact`` the contact constraint rows are one kernel with one thread per
contact (:mod:`riskdr_backends.warp_contact`) in place of MuJoCo Warp's three.
"""

from __future__ import annotations

import collections
import contextlib
import threading
import warnings
from dataclasses import dataclass, field
from typing import Any, Literal

import mujoco
import mujoco_warp as mjw
import numpy as np
import warp as wp

from riskdr_backends.warp_auto import (
    AUTO_FUSED_MAX_NV,
    CONTACT_LANES,
    check_lanes,
    contact_lanes,
    solver_lanes,
)

wp.config.quiet = True

# ---------------------------------------------------------------------- the patches' guard
#: ``mujoco-warp`` versions the patches of its internals (the launch filter that prunes
#: kernels and memsets, the fused-solver swap) were tested on. On any other version the
#: engine runs MuJoCo Warp's own path and solver, with a one-line warning.
TESTED_MUJOCO_WARP: tuple[str, ...] = ("4.0.0",)

try:  # MuJoCo Warp internals: a future layout must not break the plain path
    from mujoco_warp._src import collision_driver as _mjw_collision
    from mujoco_warp._src import constraint as _mjw_constraint
    from mujoco_warp._src import forward as _mjw_forward
    from mujoco_warp._src import smooth as _mjw_smooth
    from mujoco_warp._src import solver as _mjw_solver

    from riskdr_backends import warp_contact, warp_position, warp_solver, warp_tail, warp_velocity
except Exception as _exc:
    _mjw_solver = _mjw_forward = _mjw_smooth = _mjw_constraint = _mjw_collision = None
    warp_contact = warp_position = warp_solver = warp_tail = warp_velocity = None
    _INTERNALS_ERROR = f"{type(_exc).__name__}: {_exc}"
else:
    _INTERNALS_ERROR = ""


def installed_version() -> str:
    """The installed ``mujoco-warp`` distribution's version (``"unknown"`` if not found)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mujoco-warp")
    except PackageNotFoundError:
        return str(getattr(mjw, "__version__", "unknown"))


def patches_unsupported() -> str | None:
    """Why the patches of MuJoCo Warp internals are off here (``None``: they are on)."""
    v = installed_version()
    if v not in TESTED_MUJOCO_WARP:
        return (f"mujoco-warp {v} is not a version riskdr's warp patches were tested on "
                f"({', '.join(TESTED_MUJOCO_WARP)})")
    if _mjw_solver is None or warp_position is None:
        return f"mujoco-warp {v}'s internals did not import ({_INTERNALS_ERROR})"
    return None


_WARNED: set[str] = set()


def _warn_once(reason: str) -> None:
    if reason not in _WARNED:
        _WARNED.add(reason)
        warnings.warn_explicit(f"{reason}; using MuJoCo Warp's own solver and launches "
                               "(no pruning, no fused kernels)", RuntimeWarning,
                               "riskdr_backends.warp", 0)

def _note_fallback(part: str, reason: str) -> None:
    """Print once per reason why a fused part is off for a model (MuJoCo Warp's own
    kernels run instead): a one-line ``RuntimeWarning``."""
    _warn_fallback(f"riskdr warp backend: the {part} is off for this model ({reason}); "
                   "using MuJoCo Warp's own kernels for it")


def _warn_fallback(message: str) -> None:
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn_explicit(message, RuntimeWarning, "riskdr_backends.warp", 0)


_OPT_SKIP = frozenset({"warn_overflow", "cone"})  # warnings: the engine's; cone: sizes rows


def opt_fields() -> tuple[str, ...]:
    """The ``mujoco_warp`` ``Option`` fields a rollout may override: the integer and flag
    ones (solver, iterations, flags, ...); array fields come from the ``MjModel``."""
    import dataclasses

    out = []
    for f in dataclasses.fields(mjw.Option):
        name = f.name.lstrip("_")
        if name not in _OPT_SKIP and isinstance(f.type, type) and issubclass(f.type, int):
            out.append(name)  # int, bool and the int enums/flags; not the warp arrays
    return tuple(sorted(out))


def check_opt(opt: dict[str, Any]) -> dict[str, int | bool]:
    """``opt`` if every key names an overridable field (:func:`opt_fields`), else a
    :class:`~riskdr_core.errors.ConfigError` that names the bad key and the allowed ones."""
    from riskdr_core import ConfigError

    allowed = opt_fields()
    for key, value in opt.items():
        if key not in allowed:
            raise ConfigError(f"backend.config.opt.{key}: not a MuJoCo Warp option this "
                              f"backend can override; allowed: {', '.join(allowed)}")
        if not isinstance(value, bool | int):
            raise ConfigError(f"backend.config.opt.{key}: expected an integer or a "
                              f"boolean, got {value!r}")
    return dict(opt)


@wp.kernel
def _scatter(src: wp.array2d(dtype=wp.float32), offset: int,
             dst: wp.array2d(dtype=wp.float32)):
    w, j = wp.tid()
    dst[w, j] = src[w, offset + j]


@wp.kernel
def _start(q0: wp.array2d(dtype=wp.float32), v0: wp.array2d(dtype=wp.float32),
           qpos: wp.array2d(dtype=wp.float32), qvel: wp.array2d(dtype=wp.float32),
           act: wp.array2d(dtype=wp.float32), warm: wp.array2d(dtype=wp.float32),
           time: wp.array(dtype=wp.float32)):
    w = wp.tid()
    for i in range(qpos.shape[1]):
        qpos[w, i] = q0[w, i]
    for i in range(qvel.shape[1]):
        qvel[w, i] = v0[w, i]
        warm[w, i] = 0.0
    for i in range(act.shape[1]):
        act[w, i] = 0.0
    time[w] = 0.0


@wp.kernel
def _record(t: int, ctrl_in: wp.array3d(dtype=wp.float32),
            qpos: wp.array2d(dtype=wp.float32), qvel: wp.array2d(dtype=wp.float32),
            out_q: wp.array3d(dtype=wp.float32), out_v: wp.array3d(dtype=wp.float32),
            ctrl: wp.array2d(dtype=wp.float32)):
    """World ``w``'s state into row ``t`` of ``out_q (W, H + 1, nq)``/``out_v``, and step
    ``t``'s controls ``ctrl_in[:, t]`` into ``ctrl (W, nu)`` if ``t < H``. The fused tail
    does the same for the state it makes (``warp_tail.Tail.record``)."""
    w = wp.tid()
    for i in range(qpos.shape[1]):
        out_q[w, t, i] = qpos[w, i]
    for i in range(qvel.shape[1]):
        out_v[w, t, i] = qvel[w, i]
    if t < ctrl_in.shape[1]:
        for j in range(ctrl.shape[1]):
            ctrl[w, j] = ctrl_in[w, t, j]


def _absent(mj_model: Any, fields: tuple[str, ...], *names: str) -> bool:
    """Whether every ``MjModel`` field ``names`` is all zero and none is randomized (in
    ``fields``): the model term they make is zero in every world."""
    return all(name not in fields and not np.any(np.asarray(getattr(mj_model, name, 0)))
               for name in names)


def prunable_kernels(mj_model: Any, fields: tuple[str, ...]) -> frozenset[tuple[str, str]]:
    """The per-step ``mujoco_warp`` kernels that do nothing for ``mj_model`` when the fields
    ``fields`` are randomized, as ``(python module, kernel key)`` pairs.

    Each kernel below only adds a force term or advances a state that is identically zero
    for such a model (and stays zero: ``mujoco_warp.make_data`` zeroes it and nothing else
    writes it), so skipping its launch leaves every state bit-identical:

    * ``_gravity_force``: gravity compensation, when no body has ``gravcomp``;
    * ``_apply_ft``: applied Cartesian forces (``xfrc_applied``, never set by the engine),
      when there is no fluid model (density and viscosity 0) and no flex, which launch the
      same kernel with other forces;
    * ``_qfrc_actuator_gravcomp_limits``: actuator gravity compensation and joint actuator
      force limits, when no joint has either;
    * ``_qderiv_tendon_damping``: when there are no tendons (only the implicit integrators
      compute this derivative; with Euler it is never launched, so nothing is pruned);
    * ``_next_activation``: when there are no actuator activations (``na = 0``);
    * ``_spring_damper_dof_passive``: joint springs and dampers, when every joint stiffness,
      dof damping and actuator damping (and their polynomial terms) is 0.
    """
    m = mj_model

    def zero(*names: str) -> bool:
        return _absent(m, fields, *names)

    out = set()
    if zero("body_gravcomp"):
        out.add(("mujoco_warp._src.passive", "_gravity_force__locals__kernel"))
    if float(m.opt.density) == 0.0 and float(m.opt.viscosity) == 0.0 and int(m.nflex) == 0:
        out.add(("mujoco_warp._src.support", "_apply_ft"))
    if zero("jnt_actfrclimited", "jnt_actgravcomp"):
        out.add(("mujoco_warp._src.forward", "_qfrc_actuator_gravcomp_limits"))
    implicit = int(m.opt.integrator) in (int(mujoco.mjtIntegrator.mjINT_IMPLICIT),
                                         int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST))
    if int(m.ntendon) == 0 and implicit:
        out.add(("mujoco_warp._src.derivative", "_qderiv_tendon_damping"))
    if int(m.na) == 0:
        out.add(("mujoco_warp._src.forward", "_next_activation"))
    if zero("jnt_stiffness", "jnt_stiffnesspoly", "dof_damping", "dof_dampingpoly",
            "actuator_damping", "actuator_dampingpoly"):
        out.add(("mujoco_warp._src.passive", "_spring_damper_dof_passive"))
    return frozenset(out)


def prunable_zeroes(model: Any, pruned: frozenset[tuple[str, str]]) -> frozenset[str]:
    """The ``mujoco_warp`` ``Data`` arrays whose per-step ``zero_()`` is redundant for the
    ``mujoco_warp`` ``model`` once the kernels ``pruned`` (:func:`prunable_kernels`) are
    not launched: nothing writes them during a step, so they keep the zeros that
    ``mujoco_warp.make_data`` gave them (skipping the memset leaves every state
    bit-identical):

    * ``qfrc_gravcomp``: written only by ``_gravity_force``, when that kernel is pruned;
    * ``qfrc_adhesion``: written only by the adhesion kernel, when the model has no
      adhesion actuator (``flg_adhesion`` false);
    * ``energy``: written only by the energy computation, when ``mjENBL_ENERGY`` is off.
    """
    out = set()
    if ("mujoco_warp._src.passive", "_gravity_force__locals__kernel") in pruned:
        out.add("qfrc_gravcomp")
    if not bool(getattr(model, "flg_adhesion", True)):
        out.add("qfrc_adhesion")
    if not int(model.opt.enableflags) & int(mjw.EnableBit.ENERGY):
        out.add("energy")
    return frozenset(out)


@dataclass
class Scratch:
    """The arrays one ``mujoco_warp`` step allocates and fully rewrites, made once per data:
    the collision context (the broadphase's pair lists, ``naconmax`` long) and
    ``make_constraint``'s sparse non-zero counts ``efc_nnz (nworld,)``. Inside a CUDA graph
    each allocation is a ``MEM_ALLOC`` and a ``MEM_FREE`` node per step (8 of a ``pusht``
    step's 18 nodes); with these the step allocates nothing."""

    context: Any
    efc_nnz: Any

    @classmethod
    def of(cls, data: Any) -> Scratch:
        """Scratch arrays for ``data`` (a ``mujoco_warp`` Data), on its device."""
        from mujoco_warp._src.collision_core import create_collision_context

        with wp.ScopedDevice(data.qpos.device):
            return cls(create_collision_context(data.naconmax),
                       wp.empty((data.nworld,), dtype=int))


class _LaunchFilter:
    """While entered, ``warp.launch`` skips the kernels ``pruned`` (``(module, key)``
    pairs) and ``warp.array.zero_`` skips the arrays ``zeroed`` (their ``id``); if
    ``solve`` is given, MuJoCo Warp's constraint solver (``solver.solve(m, d)``) is
    replaced by ``solve(m, d)``, if ``tail`` is given, its integrators after the solver
    (``forward.euler(m, d)``, ``forward.implicit(m, d)``) by ``tail(m, d)``, and if
    ``velocity`` is given, its velocity stage (``forward.fwd_velocity``) by
    ``velocity(m, d)`` and the actuation and smooth-acceleration stages after it
    (``forward.fwd_actuation``, ``forward.fwd_acceleration``) by nothing (and, with
    ``tail`` too, the transmission, ``smooth.transmission``: the velocity stage writes the
    joint actuators' lengths, and nothing left reads their moments), and if
    ``position`` is given, its kinematics (``forward.fwd_kinematics``) by
    ``position(m, d)`` and the composite inertia and tendon armature after it
    (``smooth.crb``, ``smooth.tendon_armature``) by nothing, and if ``contact`` is given,
    inside ``constraint.make_constraint`` its three contact-row kernels
    (:data:`~riskdr_backends.warp_contact.REPLACED`) and the memset of ``efc.Jqvel`` they
    accumulate into are skipped and ``contact(m, d)`` appends the contact rows after the
    rest of it (``mujoco_warp.make_constraint`` called directly runs as MuJoCo Warp's); all
    of it only
    when called from this thread, and if ``scratch`` (a :class:`Scratch`) is given, the
    step's collision context and ``make_constraint``'s ``efc_nnz`` are its arrays in place
    of new ones: every other launch, memset, allocation, solve and stage (other
    threads, other kernels and arrays) goes through unchanged. Counts what it skipped in
    :attr:`skipped` (kernel keys) and :attr:`skipped_zeroes` (array ids), the replaced
    solves in :attr:`solves`, integrations in :attr:`tails`, velocity stages in
    :attr:`velocities`, position stages in :attr:`positions`, contact rows in
    :attr:`contacts` and skipped transmissions in :attr:`transmissions`."""

    _lock = threading.Lock()  # one filter installed at a time, process-wide (never nested)

    def __init__(self, pruned: frozenset[tuple[str, str]],
                 zeroed: frozenset[int] = frozenset(), solve: Any = None,
                 tail: Any = None, velocity: Any = None, position: Any = None,
                 contact: Any = None, scratch: Scratch | None = None):
        self.pruned = pruned
        self.scratch = scratch
        self.zeroed = zeroed
        self.solve = solve
        self.tail = tail
        self.velocity = velocity
        self.position = position
        self.contact = contact
        self.solves = self.tails = self.velocities = self.positions = self.contacts = 0
        self.transmissions = 0  # skipped (with the fused velocity stage and tail)
        self.skipped: collections.Counter[str] = collections.Counter()
        self.skipped_zeroes: collections.Counter[int] = collections.Counter()

    def __enter__(self) -> _LaunchFilter:
        if self.contact is not None and warp_contact is None:
            raise RuntimeError(f"the fused contact rows need MuJoCo Warp's internals "
                               f"({_INTERNALS_ERROR})")
        self._lock.acquire()
        self._thread = thread = threading.get_ident()
        self._launch = launch = wp.launch
        self._launch_tiled = launch_tiled = wp.launch_tiled
        self._zero = zero = wp.array.zero_
        pruned, zeroed = self.pruned, self.zeroed
        replaced = warp_contact.REPLACED if self.contact is not None else frozenset()
        # inside the wrapped make_constraint (this thread only): the id of the data's
        # efc.Jqvel, whose memset only feeds the replaced tiled Jacobian's atomic sums
        inside: list[int | None] = [None]
        skipped, skipped_zeroes = self.skipped, self.skipped_zeroes

        def skip(kernel: Any) -> bool:
            func = getattr(kernel, "func", None)
            key = (getattr(func, "__module__", None), getattr(kernel, "key", None))
            if ((key in pruned or (inside[0] is not None and key in replaced))
                    and threading.get_ident() == thread):
                skipped[key[1]] += 1
                return True
            return False

        def filtered(kernel: Any, *args: Any, **kwargs: Any) -> Any:
            return None if skip(kernel) else launch(kernel, *args, **kwargs)

        def filtered_tiled(kernel: Any, *args: Any, **kwargs: Any) -> Any:
            return None if skip(kernel) else launch_tiled(kernel, *args, **kwargs)

        def zero_(array: Any) -> Any:
            if ((id(array) in zeroed or id(array) == inside[0])
                    and threading.get_ident() == thread):
                skipped_zeroes[id(array)] += 1
                return None
            return zero(array)

        wp.launch = filtered
        wp.launch_tiled = filtered_tiled
        if zeroed or replaced:
            wp.array.zero_ = zero_
        self._solve = upstream = getattr(_mjw_solver, "solve", None)
        if self.solve is not None:
            fused = self.solve

            def solve(m: Any, d: Any) -> None:
                if threading.get_ident() != thread:
                    return upstream(m, d)
                self.solves += 1
                return fused(m, d)

            _mjw_solver.solve = solve
        self._make_constraint = make_constraint = getattr(_mjw_constraint,
                                                          "make_constraint", None)
        self._empty = empty = wp.empty
        self._context = upstream_context = getattr(_mjw_collision,
                                                   "create_collision_context", None)
        scratch = self.scratch
        if scratch is not None:
            def context(naconmax: int) -> Any:
                if (threading.get_ident() != thread
                        or naconmax != scratch.context.collision_pair.shape[0]):
                    return upstream_context(naconmax)
                return scratch.context

            _mjw_collision.create_collision_context = context
        if self.contact is not None or scratch is not None:
            contact = self.contact
            nnz = scratch.efc_nnz if scratch is not None else None

            def efc_nnz(shape: Any = None, dtype: Any = float, *args: Any,
                        **kwargs: Any) -> Any:
                # make_constraint's one allocation: wp.empty((d.nworld,), dtype=int)
                if (nnz is not None and threading.get_ident() == thread and not args
                        and not kwargs and dtype is int and tuple(shape) == nnz.shape):
                    return nnz
                return empty(shape, dtype, *args, **kwargs)

            def constraint(m: Any, d: Any) -> None:
                if threading.get_ident() != thread:
                    return make_constraint(m, d)
                if contact is not None:
                    inside[0] = id(d.efc.Jqvel)
                if nnz is not None:
                    wp.empty = efc_nnz
                try:  # its three contact kernels and their Jqvel memset skipped (above)
                    make_constraint(m, d)
                finally:
                    inside[0] = None
                    wp.empty = empty
                if contact is not None:
                    self.contacts += 1
                    contact(m, d)

            _mjw_constraint.make_constraint = constraint
        self._stages = {(_mjw_forward, name): getattr(_mjw_forward, name, None)
                        for name in ("euler", "implicit", "fwd_velocity", "fwd_actuation",
                                     "fwd_acceleration", "fwd_kinematics")}
        self._stages.update({(_mjw_smooth, name): getattr(_mjw_smooth, name, None)
                             for name in ("crb", "tendon_armature", "transmission")})

        def swap(name: str, fused: Any, counter: str | None,
                 module: Any = _mjw_forward) -> None:
            upstream_stage = self._stages[module, name]

            def stage(m: Any, d: Any, *args: Any, **kwargs: Any) -> None:
                if threading.get_ident() != thread:
                    return upstream_stage(m, d, *args, **kwargs)
                if counter is not None:
                    setattr(self, counter, getattr(self, counter) + 1)
                return fused(m, d)

            setattr(module, name, stage)

        if self.tail is not None:
            swap("euler", self.tail, "tails")
            swap("implicit", self.tail, "tails")
        if self.velocity is not None:
            swap("fwd_velocity", self.velocity, "velocities")
            swap("fwd_actuation", _nothing, None)
            swap("fwd_acceleration", _nothing, None)
            if self.tail is not None:  # the fused stages write or read no moment either
                swap("transmission", _nothing, "transmissions", _mjw_smooth)
        if self.position is not None:
            swap("fwd_kinematics", self.position, "positions")
            swap("crb", _nothing, None, _mjw_smooth)
            swap("tendon_armature", _nothing, None, _mjw_smooth)
        return self

    def __exit__(self, *exc: Any) -> None:
        wp.launch = self._launch
        wp.launch_tiled = self._launch_tiled
        wp.array.zero_ = self._zero
        if _mjw_solver is not None:
            _mjw_solver.solve = self._solve
        wp.empty = self._empty
        if _mjw_constraint is not None:
            _mjw_constraint.make_constraint = self._make_constraint
        if _mjw_collision is not None:
            _mjw_collision.create_collision_context = self._context
        if _mjw_forward is not None:
            for (module, name), upstream in self._stages.items():
                setattr(module, name, upstream)
        self._lock.release()


def _nothing(m: Any, d: Any) -> None:
    """A stage the fused velocity stage has already done."""


def _float_view(a: Any, rows: int) -> Any:
    """``a`` (a contiguous warp array with ``rows`` leading rows) as float32 ``(rows, n)``."""
    n = a.size * wp.types.type_size(a.dtype) // rows
    return wp.array(ptr=a.ptr, dtype=wp.float32, shape=(rows, n), device=a.device,
                    copy=False)


@dataclass
class _Group:
    """One group of worlds ``rows`` of a rollout: its own model, data and CUDA graph."""

    rows: slice
    model: Any
    data: Any
    views: list[tuple[Any, int]]  # (float view of a model field (W_g, n_f), offset in theta)
    zeroed: frozenset[int] = frozenset()  # ids of data arrays whose zero_() is skipped
    solve: Any = None  # the fused constraint solver's solve(m, d), None: MuJoCo Warp's
    tail: Any = None  # the fused integration tail's tail(m, d), None: MuJoCo Warp's
    velocity: Any = None  # the fused velocity stage's velocity(m, d), None: MuJoCo Warp's
    position: Any = None  # the fused position stage's position(m, d), None: MuJoCo Warp's
    contact: Any = None  # the fused contact rows' rows(m, d), None: MuJoCo Warp's
    scratch: Scratch | None = None  # the step's own allocations, made once
    resets: frozenset[int] = frozenset()  # ids of the counts the position stage zeroes
    graph: Any = None  # the captured steps of this group (CUDA)
    stream: Any = None  # the stream its graph was captured on and replays on

    @property
    def pruned(self) -> frozenset[tuple[str, str]]:
        """The kernels its steps skip besides the engine's: the constraint-count reset
        when the position stage does it (``resets``)."""
        return warp_position.RESET_KERNELS if self.resets else frozenset()


@dataclass
class _Buffers:
    """Everything a rollout of ``W`` worlds × ``H`` steps touches on one device: staging
    buffers of all ``W`` worlds and the groups that split them."""

    groups: list[_Group]
    theta: Any
    qpos0: Any
    qvel0: Any
    ctrl: Any
    out_q: Any
    out_v: Any
    graph: Any = None  # None: not captured yet; True: every group captured; False: failed
    ready: Any = None  # with several groups: the event they wait on (inputs staged)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def model(self) -> Any:
        """The first group's ``mujoco_warp`` model (every group's options are the same)."""
        return self.groups[0].model


def split_worlds(W: int, streams: int) -> list[slice]:
    """``W`` worlds as ``min(streams, W)`` contiguous groups whose sizes differ by at most
    one (the first ones take the remainder)."""
    n = max(1, min(int(streams), W))
    q, r = divmod(W, n)
    out, start = [], 0
    for g in range(n):
        stop = start + q + (g < r)
        out.append(slice(start, stop))
        start = stop
    return out


class WarpEngine:
    """Rollouts of one planner ``MjModel`` whose randomized fields are ``fields``.

    Args:
      mj_model: the planner's model (its timestep is the rollout's).
      fields: the randomized ``MjModel`` field names; their values travel packed in
        ``theta (W, P)`` in this order, each flattened row-major.
      nconmax: contacts allocated per world (``naconmax = W * nconmax``).
      njmax: constraint rows allocated per world.
      graph: capture each rollout in a CUDA graph (CUDA only).
      max_cached: how many ``(W, H)`` buffer sets to keep (least recently used go).
      opt: ``Model.opt`` overrides of the rollouts (see :func:`check_opt`).
      streams: split the ``W`` worlds into this many groups (:func:`split_worlds`), each
        with its own model, data and CUDA graph, replayed concurrently on its own CUDA
        stream. Each world's physics is the same in any group (worlds never interact), so
        results do not depend on it. On Push-T it is slower (each group launches the whole
        kernel chain and the GPU's launch throughput is the limit; docs/performance.md).
      prune: skip the launches of the kernels that do nothing for this model
        (:func:`prunable_kernels`) and the memsets of arrays that stay zero
        (:func:`prunable_zeroes`); bit-identical states.
      fused_solver: solve the constraints with :mod:`riskdr_backends.warp_solver` (one
        kernel per step instead of MuJoCo Warp's ~50) where the model allows it
        (:attr:`fused_solver_reason` says why not); the same Newton method, results equal
        to the solver's tolerance.
      fused_solver_lanes: threads per world of the fused solver on CUDA (one of
        :data:`~riskdr_backends.warp_auto.SOLVER_LANES`, or ``"auto"``:
        :func:`~riskdr_backends.warp_auto.solver_lanes` by the rollout's number of worlds);
        the same method, its sums over rows in another order.
      fused_contact: write the contact constraint rows with
        :mod:`riskdr_backends.warp_contact` (one kernel per step, one thread per contact,
        instead of MuJoCo Warp's three) where the model allows it
        (:attr:`fused_contact_reason` says why not); the same rows to float32 rounding.
      fused_contact_lanes: threads per contact of the fused contact rows on CUDA (one of
        :data:`~riskdr_backends.warp_auto.CONTACT_LANES`, or ``"auto"``:
        :func:`~riskdr_backends.warp_auto.contact_lanes` by the rollout's number of
        worlds); each writes every n-th of the contact's rows; one on the CPU.
      fused_tail: integrate with :mod:`riskdr_backends.warp_tail` (one kernel per step
        instead of MuJoCo Warp's ~10-14 after the solver) where the model allows it
        (:attr:`fused_tail_reason` says why not); the same integrator, states equal to
        float32 rounding.
      fused_velocity: run the step's velocity, actuation and smooth-acceleration stages
        with :mod:`riskdr_backends.warp_velocity` (one kernel per step instead of MuJoCo
        Warp's ~15) where the model allows it and the fused solver is on
        (:attr:`fused_velocity_reason` says why not); the same quantities to float32
        rounding.
      fused_position: compute the step's kinematics, centres of mass, ``cinert``,
        ``cdof``, ``crb`` and ``M`` with :mod:`riskdr_backends.warp_position` (one kernel
        per step instead of MuJoCo Warp's ~11) where the model allows it
        (:attr:`fused_position_reason` says why not); the same quantities to float32
        rounding.

    ``fused_contact``, ``fused_tail``, ``fused_velocity`` and ``fused_position`` may be
    ``"auto"``: on where the
    model has at most :data:`~riskdr_backends.warp_auto.AUTO_FUSED_MAX_NV` dofs
    (:attr:`auto_reason` says why not).
    """

    def __init__(self, mj_model: Any, fields: tuple[str, ...], nconmax: int, njmax: int,
                 graph: bool = True, max_cached: int = 4,
                 opt: dict[str, int | bool] | None = None, streams: int = 1,
                 prune: bool = True, fused_solver: bool = True,
                 fused_solver_lanes: int | Literal["auto"] = 1,
                 fused_contact: bool | Literal["auto"] = True,
                 fused_contact_lanes: int | Literal["auto"] = 1,
                 fused_tail: bool | Literal["auto"] = True,
                 fused_velocity: bool | Literal["auto"] = True,
                 fused_position: bool | Literal["auto"] = True):
        if int(streams) < 1:
            raise ValueError(f"streams must be >= 1, got {streams}")
        #: why ``"auto"`` turned fused smooth-dynamics stages or the contact rows off (None:
        #: it did not)
        self.auto_reason: str | None = None
        stages = {"fused_position": fused_position, "fused_velocity": fused_velocity,
                  "fused_tail": fused_tail, "fused_contact": fused_contact}
        auto = [k for k, v in stages.items() if isinstance(v, str)]
        for k in auto:
            if stages[k] != "auto":
                raise ValueError(f"{k} must be true, false or 'auto', got {stages[k]!r}")
        if auto and mj_model.nv > AUTO_FUSED_MAX_NV:
            self.auto_reason = (f"auto: nv = {mj_model.nv} > {AUTO_FUSED_MAX_NV}, where "
                                "MuJoCo Warp's own kernels are faster")
            names = ", ".join(k.removeprefix("fused_") for k in auto)
            _warn_fallback(f"riskdr warp backend: the fused {names} stage(s) are off for "
                           f"this model ({self.auto_reason}); --option warp.{auto[0]}=true "
                           "turns one on")
        fused_position, fused_velocity, fused_tail, fused_contact = (
            (self.auto_reason is None) if isinstance(v, str) else bool(v)
            for v in stages.values())
        off = {k: (self.auto_reason if k in auto and self.auto_reason else "turned off")
               for k in stages}
        self.streams = int(streams)
        self.opt = check_opt(dict(opt or {}))
        self.mj_model = mj_model
        self.fields = tuple(fields)
        self._no_frictionloss = _absent(mj_model, self.fields, "dof_frictionloss",
                                        "tendon_frictionloss")
        #: why the patches of MuJoCo Warp internals are off (None: allowed on this version)
        self.patches_reason = patches_unsupported()
        if self.patches_reason is not None:
            if (prune or fused_solver or fused_contact or fused_tail or fused_velocity
                    or fused_position):
                _warn_once(self.patches_reason)
            prune = fused_solver = fused_contact = False
            fused_tail = fused_velocity = fused_position = False
        self.prune = bool(prune)
        self.pruned = prunable_kernels(mj_model, self.fields) if prune else frozenset()
        self.fused_solver = bool(fused_solver)
        self.fused_solver_lanes = check_lanes(fused_solver_lanes)
        #: the fused solver's threads per world by the number of worlds of a rollout built
        self.solver_lanes_used: dict[int, int] = {}
        #: why the fused solver is not used (None: it is; set once a model is built)
        self.fused_solver_reason: str | None = (
            None if fused_solver else self.patches_reason or "turned off")
        self.fused_contact = bool(fused_contact)
        self.fused_contact_lanes = check_lanes(fused_contact_lanes, CONTACT_LANES,
                                               "fused_contact_lanes")
        #: the fused contact rows' threads per contact by rollout size (worlds → lanes)
        self.contact_lanes_used: dict[int, int] = {}
        #: why the fused contact rows are not used (None: they are; set once a model is
        #: built)
        self.fused_contact_reason: str | None = (
            None if fused_contact else self.patches_reason or off["fused_contact"])
        self.fused_tail = bool(fused_tail)
        #: why the fused integration tail is not used (None: it is; set once a model is
        #: built)
        self.fused_tail_reason: str | None = (
            None if fused_tail else self.patches_reason or off["fused_tail"])
        self.fused_velocity = bool(fused_velocity)
        #: why the fused velocity stage is not used (None: it is; set once a model is built)
        self.fused_velocity_reason: str | None = (
            None if fused_velocity else self.patches_reason or off["fused_velocity"])
        self.fused_position = bool(fused_position)
        #: why the fused position stage is not used (None: it is; set once a model is built)
        self.fused_position_reason: str | None = (
            None if fused_position else self.patches_reason or off["fused_position"])
        self.sizes = tuple(int(np.prod(np.shape(getattr(mj_model, f)))) for f in fields)
        self.offsets = tuple(int(o) for o in np.cumsum((0, *self.sizes))[:-1])
        self.width = max(1, sum(self.sizes))  # warp arrays need a non-empty row
        self.nconmax, self.njmax = int(nconmax), int(njmax)
        self.graph = graph
        self.max_cached = max_cached
        self._cache: collections.OrderedDict[tuple, _Buffers] = collections.OrderedDict()
        self._lock = threading.Lock()
        self.callable = wp.jax_callable(
            self._make_callback(), num_outputs=2,
            graph_mode=wp.JaxCallableGraphMode.NONE, vmap_method="broadcast_all")

    # ------------------------------------------------------------------ buffers
    def _group(self, rows: slice, device: Any, worlds: int) -> _Group:
        """Model and data of ``rows.stop - rows.start`` worlds on ``device``, of a rollout
        of ``worlds`` worlds in all (its groups replay concurrently)."""
        m = self.mj_model
        W = rows.stop - rows.start
        with wp.ScopedDevice(device):
            model = mjw.put_model(m, batch_sizes={f: W for f in self.fields})
            for key, value in self.opt.items():
                setattr(model.opt, key, value)
            # camera and light poses never reach the recorded states (costs see qpos and
            # qvel only): with no cameras and lights, Warp skips their two kernels per step
            model.ncam = model.nlight = 0
            if self._no_frictionloss and "disableflags" not in self.opt:
                # no dof or tendon has friction loss (and none is randomized): the per-step
                # kernel that would make its constraint rows has nothing to do
                model.opt.disableflags = (int(model.opt.disableflags)
                                          | int(mjw.DisableBit.FRICTIONLOSS))
            # the planner's fixed solver and line-search iteration budgets run out often
            # and by design (MJX runs the same fixed budgets silently): those overflows
            # would print once per world and step from the GPU. Contact and constraint
            # overflows (which drop contacts) still warn.
            model.opt.warn_overflow = (int(model.opt.warn_overflow)
                                       & ~int(mjw.OverflowType.LS_ITERATIONS)
                                       & ~int(mjw.OverflowType.ITERATIONS))
            data = mjw.make_data(m, nworld=W, naconmax=W * self.nconmax, njmax=self.njmax)
            views = []
            for f, off, n in zip(self.fields, self.offsets, self.sizes, strict=True):
                view = _float_view(getattr(model, f), W)
                if view.shape[1] != n:
                    raise RuntimeError(f"mujoco_warp's Model.{f} holds {view.shape[1]} floats "
                                       f"per world, the MjModel {n}")
                views.append((view, off))
        names = prunable_zeroes(model, self.pruned) if self.prune else frozenset()
        zeroed = frozenset(id(getattr(data, name)) for name in names)
        solve = None
        if self.fused_solver:
            self.fused_solver_reason = warp_solver.unsupported(model, self.njmax)
            if self.fused_solver_reason is not None:
                _note_fallback("fused solver", self.fused_solver_reason)
            else:
                lanes = solver_lanes(self.fused_solver_lanes, model.nv, self.njmax, worlds,
                                     wp.get_device(device).is_cpu)
                self.solver_lanes_used[worlds] = lanes
                solve = warp_solver.Solver(model, device, lanes)
        contact = None
        if self.fused_contact:
            self.fused_contact_reason = warp_contact.unsupported(model)
            if self.fused_contact_reason is not None:
                _note_fallback("fused contact rows", self.fused_contact_reason)
            else:
                lanes = contact_lanes(self.fused_contact_lanes, warp_contact.max_rows(model),
                                      worlds, wp.get_device(device).is_cpu)
                self.contact_lanes_used[worlds] = lanes
                contact = warp_contact.Rows(lanes)
        tail = None
        if self.fused_tail:
            self.fused_tail_reason = warp_tail.unsupported(model, self.fields)
            if self.fused_tail_reason is not None:
                _note_fallback("fused integration tail", self.fused_tail_reason)
            else:
                tail = warp_tail.Tail(model, device)
        velocity = None
        if self.fused_velocity:
            self.fused_velocity_reason = (
                "it needs the fused solver (MuJoCo Warp's solver reads the factor of M "
                "that the fused stage does not write)" if solve is None
                else warp_velocity.unsupported(model, self.fields))
            if self.fused_velocity_reason is not None:
                _note_fallback("fused velocity stage", self.fused_velocity_reason)
            else:
                velocity = warp_velocity.Velocity(model, device)
        position = None
        if self.fused_position:
            self.fused_position_reason = warp_position.unsupported(model, self.fields)
            if self.fused_position_reason is not None:
                _note_fallback("fused position stage", self.fused_position_reason)
            else:
                position = warp_position.Position(model, device)
        resets: frozenset[int] = frozenset()
        if position is not None and not model.is_sparse:
            # its launch zeroes the step's counts: two memsets and a kernel fewer per step
            position.resets = True
            resets = frozenset({id(data.nacon), id(data.ncollision)})
        scratch = Scratch.of(data) if self.patches_reason is None else None
        return _Group(rows=rows, model=model, data=data, views=views, zeroed=zeroed,
                      solve=solve, tail=tail, velocity=velocity, position=position,
                      contact=contact, scratch=scratch, resets=resets)

    def _allocate(self, W: int, H: int, device: Any) -> _Buffers:
        m = self.mj_model
        groups = [self._group(rows, device, W) for rows in split_worlds(W, self.streams)]
        with wp.ScopedDevice(device):
            z = lambda *shape: wp.zeros(shape, dtype=wp.float32)  # noqa: E731
            return _Buffers(groups=groups, theta=z(W, self.width), qpos0=z(W, m.nq),
                            qvel0=z(W, m.nv), ctrl=z(W, H, m.nu), out_q=z(W, H + 1, m.nq),
                            out_v=z(W, H + 1, m.nv))

    def buffers(self, W: int, H: int, device: Any) -> _Buffers:
        """The (cached) buffers of ``W`` worlds × ``H`` steps on ``device``."""
        key = (str(device), W, H)
        with self._lock:
            buf = self._cache.get(key)
            if buf is None:
                buf = self._cache[key] = self._allocate(W, H, device)
                while len(self._cache) > self.max_cached:
                    self._cache.popitem(last=False)
            self._cache.move_to_end(key)
            return buf

    def warm(self, device: Any = None) -> None:
        """Compile this model's step kernels on ``device`` (default: JAX's first device), or
        load them from Warp's kernel cache, by stepping one world once from ``qpos0``.

        MuJoCo Warp compiles a module the first time one of its kernels launches; without
        this, that first launch happens inside the first timed rollout (65 s of the fused
        kernels of ``cube_rotate`` on an H200). The fused kernels and nearly all of MuJoCo
        Warp's depend on the model only, not on the number of worlds; the few that do are
        compiled at their first launch as before.
        """
        if device is None:
            import jax

            device = wp.device_from_jax(jax.devices()[0])
        b = self._allocate(1, 1, device)
        b.qpos0.assign(np.asarray(self.mj_model.qpos0, np.float32)[None])
        self._steps(b)
        # "auto" lanes: one world took the solver's and contact rows' blocks of lanes;
        # rollouts of many worlds take their one-thread kernels, compiled here too
        laned = [part for g in b.groups for part, setting in (
            (g.solve, self.fused_solver_lanes), (g.contact, self.fused_contact_lanes))
            if part is not None and part.lanes != 1 and setting == "auto"]
        if laned:
            for part in laned:
                part.lanes = 1
            self._steps(b)
        wp.synchronize_device(device)

    def clear(self) -> None:
        """Free every cached model, data, staging buffer and graph."""
        with self._lock:
            self._cache.clear()

    # ------------------------------------------------------------------ the rollout
    def _steps(self, b: _Buffers, g: _Group | None = None,
               after_step: Any = None) -> None:
        """Launch one rollout of group ``g`` (all groups, one after the other, if None) on
        the current stream: staging inputs → staging outputs. ``after_step(t, group)``, if
        given, runs on the host after step ``t`` is launched (diagnostics; never captured).
        """
        if g is None:
            for group in b.groups:
                self._steps(b, group, after_step)
            return
        fused = (g.solve, g.tail, g.velocity, g.position, g.contact)
        pruned = self.pruned | g.pruned
        prune = (_LaunchFilter(pruned, g.zeroed | g.resets, *fused, scratch=g.scratch)
                 if pruned or g.zeroed or g.scratch is not None
                 or any(f is not None for f in fused)
                 else contextlib.nullcontext())
        with prune:
            self._launch_steps(b, g, after_step)

    def _launch_steps(self, b: _Buffers, g: _Group, after_step: Any) -> None:
        rows, d = g.rows, g.data
        theta, q0, v0 = b.theta[rows], b.qpos0[rows], b.qvel0[rows]
        ctrl, out_q, out_v = b.ctrl[rows], b.out_q[rows], b.out_v[rows]
        W, H = ctrl.shape[0], ctrl.shape[1]
        for view, off in g.views:
            wp.launch(_scatter, dim=view.shape, inputs=[theta, off], outputs=[view])
        wp.launch(_start, dim=W, inputs=[q0, v0],
                  outputs=[d.qpos, d.qvel, d.act, d.qacc_warmstart, d.time])
        # with the fused tail (and no host hook between steps) each step's tail records
        # its new state and loads the next controls in its own launch, as _record would
        merged = g.tail is not None and after_step is None
        try:
            for t in range(H + 1):
                if t == 0 or not merged:
                    wp.launch(_record, dim=W, inputs=[t, ctrl, d.qpos, d.qvel],
                              outputs=[out_q, out_v, d.ctrl])
                if t < H:
                    if merged:
                        g.tail.record = (t + 1, ctrl, out_q, out_v)
                    mjw.step(g.model, d)
                    if after_step is not None:
                        after_step(t, g)
        finally:
            if merged:
                g.tail.record = None

    def run(self, b: _Buffers) -> None:
        """One rollout on ``b``'s staging buffers (graph replay where captured).

        On CUDA each group's steps are captured once into its own graph on its own stream;
        a replay forks from the current stream (JAX's) to the groups' streams and joins
        back, so the groups run concurrently. If capturing fails (an old driver, a kernel
        that syncs with the host), the steps run uncaptured from then on, with one
        warning: slower, same results.
        """
        device = b.ctrl.device
        if not (self.graph and device.is_cuda) or b.graph is False:
            self._steps(b)
            return
        if b.graph is None:
            self._steps(b)  # loads every kernel's module outside the capture
            try:
                for g in b.groups:  # capture off JAX's stream, replay on the group's
                    g.stream = wp.Stream(device)
                    with wp.ScopedStream(g.stream, sync_enter=False), \
                            wp.ScopedCapture(force_module_load=False) as capture:
                        self._steps(b, g)
                    g.graph = capture.graph
                b.ready = wp.Event(device)
                b.graph = True
            except Exception as exc:  # any capture failure degrades to uncaptured steps
                b.graph = False
                warnings.warn(f"riskdr warp backend: CUDA graph capture failed "
                              f"({type(exc).__name__}: {exc}); running the steps "
                              "uncaptured", RuntimeWarning, stacklevel=2)
            return  # this call's rollout is the one that _steps just ran
        if len(b.groups) == 1:
            wp.capture_launch(b.groups[0].graph)
            return
        # JAX's stream comes wrapped anew on every call: record into the buffers' own
        # event (its per-call default would create one); the joins use each group
        # stream's cached event
        main = wp.get_stream(device)
        main.record_event(b.ready)
        for g in b.groups:
            g.stream.wait_event(b.ready)
            wp.capture_launch(g.graph, stream=g.stream)
        for g in b.groups:
            main.wait_stream(g.stream)

    def _make_callback(self) -> Any:
        engine = self

        def rollout(theta: wp.array2d(dtype=wp.float32), qpos0: wp.array2d(dtype=wp.float32),
                    qvel0: wp.array2d(dtype=wp.float32), ctrl: wp.array3d(dtype=wp.float32),
                    qpos: wp.array3d(dtype=wp.float32), qvel: wp.array3d(dtype=wp.float32)):
            W, H = ctrl.shape[0], ctrl.shape[1]
            b = engine.buffers(W, H, ctrl.device)
            with b.lock:
                wp.copy(b.theta, theta)
                wp.copy(b.qpos0, qpos0)
                wp.copy(b.qvel0, qvel0)
                wp.copy(b.ctrl, ctrl)
                engine.run(b)
                wp.copy(qpos, b.out_q)
                wp.copy(qvel, b.out_v)

        return rollout

    def __call__(self, theta: Any, qpos0: Any, qvel0: Any, ctrl: Any) -> tuple[Any, Any]:
        """JAX arrays in, JAX arrays out (see the module docstring for shapes); jittable."""
        W, H = ctrl.shape[0], ctrl.shape[1]
        m = self.mj_model
        qpos, qvel = self.callable(
            theta, qpos0, qvel0, ctrl,
            output_dims={"qpos": (W, H + 1, m.nq), "qvel": (W, H + 1, m.nv)})
        return qpos, qvel

    def pack(self, theta: dict[str, Any]) -> Any:
        """``theta`` (field → ``(R, *shape)``) as float32 ``(R, P)`` in :attr:`fields` order."""
        import jax.numpy as jnp

        if not self.fields:
            R = 1 if not theta else next(iter(theta.values())).shape[0]
            return jnp.zeros((R, 1), jnp.float32)
        missing = sorted(set(self.fields) - set(theta))
        if missing:
            raise ValueError(f"theta lacks the randomized fields {missing}")
        R = theta[self.fields[0]].shape[0]
        return jnp.concatenate([jnp.reshape(jnp.asarray(theta[f], jnp.float32), (R, -1))
                                for f in self.fields], axis=1)


__all__ = ["WarpEngine"]
