"""The ``"auto"`` policies of the fused smooth-dynamics stages and contact rows and of the
fused solver's and contact rows' lanes, shared by the backend's config
(:mod:`riskdr_backends.warp_backend`, which needs no MuJoCo Warp) and the engine."""

#: ``"auto"`` turns the fused smooth-dynamics stages (position, velocity, tail) on up to this
#: many dofs. Each runs one thread per world through the model's bodies and dofs in
#: sequence, where MuJoCo Warp's kernels spread them over more threads. Measured on an H200
#: (riskdr bench, R = 16 replan, benchmarks/nv_family.py's chains for nv 7, 9, 11): faster
#: at nv = 5 (pusht: 13.9 against 14.9 ms; pivot: 15.8 against 18.6 ms), nv = 7 (13.84
#: against 15.73 ms) and nv = 9 (24.37 against 24.72 ms), slower at nv = 11 (30.43 against
#: 25.57 ms) and nv = 15 (cube_rotate: 47.4 against 38.2 ms). The fused contact rows (one
#: thread per contact, its rows over every dof in sequence) inherit the cut-off: measured
#: faster at nv = 5 (pusht: 14.31 against 14.95 ms per R = 16 replan).
AUTO_FUSED_MAX_NV = 9

#: Threads per world the fused solver may take (:func:`solver_lanes`): lane ``l`` of a
#: world owns its constraint rows ``l, l + lanes, ...`` and every sum over rows is a block
#: sum, so a world's solve runs on ``lanes`` threads instead of one.
SOLVER_LANES = (1, 2, 4, 8, 16, 32)

#: ``"auto"`` gives the fused solver a block of lanes per world (the smallest power of two
#: at least ``njmax``, at most 32) for models of at most ``AUTO_FUSED_MAX_NV`` dofs in
#: rollouts of up to this many worlds, where the replan is latency-bound (one thread per
#: world leaves the GPU nearly idle and each world's rows run in sequence); one thread per
#: world beyond. Measured on an H100 (pusht, K = 128, riskdr bench): 32 lanes take the
#: replan from 12.38 to 8.75 ms at 128 worlds and from 13.33 to 10.56 ms at 2,048; at
#: 8,192 it is the same within noise (18.23 against 18.46 ms), and at 122,880 the rollout
#: is slower (206.1 against 178.9 ms: the GPU is full and most lanes idle). cube_rotate
#: (nv = 15; every lane holds and factors the 15 × 15 Hessian) is slower with 32 lanes
#: even at 2,048 worlds: 78.4 against 48.4 ms per rollout.
AUTO_LANES_MAX_WORLDS = 4096


#: Threads per contact the fused contact rows may take (:func:`contact_lanes`): lane ``l``
#: writes the contact's rows ``l, l + lanes, ...`` (a pyramidal condim-3 contact has 4).
CONTACT_LANES = (1, 2, 4, 8, 16)

#: ``"auto"`` gives the fused contact rows a block of lanes per contact (the smallest power
#: of two at least the model's rows per contact) in rollouts of up to this many worlds.
#: The launch covers the contact capacity, a block per contact slot: blocks of 4 threads
#: fill a GPU's resident-block slots long before its threads. Measured on an H200 (pusht,
#: K = 128, riskdr bench, 4 lanes against 1): 7.46 against 8.18 ms per replan at 128
#: worlds, 12.70 against 9.40 at 2,048 and 31.08 against 16.86 at 8,192.
AUTO_CONTACT_LANES_MAX_WORLDS = 128


def check_lanes(setting: int | str, allowed: tuple[int, ...] = SOLVER_LANES,
                name: str = "fused_solver_lanes") -> int | str:
    """``setting`` if it is one of ``allowed`` or ``"auto"``, else ValueError naming
    ``name``."""
    if setting != "auto" and setting not in allowed:
        raise ValueError(f"{name} must be one of {allowed} or 'auto', got {setting!r}")
    return setting


def solver_lanes(setting: int | str, nv: int, njmax: int, worlds: int, cpu: bool) -> int:
    """Threads per world of the fused solver for a rollout of ``worlds`` worlds of a model
    with ``nv`` dofs and ``njmax`` rows each: ``setting`` (one of :data:`SOLVER_LANES`, or
    ``"auto"``); one on the CPU, where Warp's blocks are one thread wide."""
    if check_lanes(setting) != "auto":
        return 1 if cpu else int(setting)
    if cpu or worlds > AUTO_LANES_MAX_WORLDS or nv > AUTO_FUSED_MAX_NV:
        return 1
    return next(n for n in SOLVER_LANES if n >= min(int(njmax), SOLVER_LANES[-1]))


def contact_lanes(setting: int | str, rows: int, worlds: int, cpu: bool) -> int:
    """Threads per contact of the fused contact rows for a rollout of ``worlds`` worlds of a
    model whose contacts have at most ``rows`` constraint rows: ``setting`` (one of
    :data:`CONTACT_LANES`, or ``"auto"``); one on the CPU."""
    if check_lanes(setting, CONTACT_LANES, "fused_contact_lanes") != "auto":
        return 1 if cpu else int(setting)
    if cpu or worlds > AUTO_CONTACT_LANES_MAX_WORLDS:
        return 1
    return next(n for n in CONTACT_LANES if n >= min(int(rows), CONTACT_LANES[-1]))
