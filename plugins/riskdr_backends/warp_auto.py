"""The ``"auto"`` policies of the fused smooth-dynamics stages and contact rows and of the
fused solver's and contact rows' lanes, shared by the backend's config
(:mod:`riskdr_backends.warp_backend`, which needs no MuJoCo Warp) and the engine."""

#: ``"auto"`` turns the fused smooth-dynamics stages (position, velocity, tail) and contact
#: rows on up to this many dofs. Each runs one thread per world through the model's bodies
#: and dofs in sequence, where MuJoCo Warp's kernels spread them over more threads.
#: Measured on one H100 with the kernels generated per topology and the step's counts reset
#: by the position stage (riskdr bench, R = 16 replan, benchmarks/nv_family.py's chains,
#: fused against MuJoCo Warp's, ms): nv = 9 18.69 against 22.80 (0.82), nv = 11 26.33
#: against 29.82 (0.88), nv = 13 32.35 against 34.23 (0.95), nv = 15 36.65 against 37.26
#: (0.98, within the spread between processes); cube_rotate (nv = 15) 40.39 against 39.62
#: (1.02). Up to 13 the fused stages are clearly faster; at 15 they no longer pay for their
#: compile time (the unrolled kernels grow with the model).
AUTO_FUSED_MAX_NV = 13

#: ``"auto"`` gives the fused solver its block of lanes (:func:`solver_lanes`) only for
#: models of at most this many dofs: every lane holds and factors the ``nv × nv`` Hessian.
#: Measured on an H100: 32 lanes help pusht (nv = 5, below) and cost cube_rotate (nv = 15)
#: 78.4 against 48.4 ms per R = 16 rollout; nv = 9 is the largest measured with lanes
#: (benchmarks/nv_family.py: 18.69 ms per replan with 32).
AUTO_LANES_MAX_NV = 9

#: Threads per world the fused solver may take (:func:`solver_lanes`): lane ``l`` of a
#: world owns its constraint rows ``l, l + lanes, ...`` and every sum over rows is a block
#: sum, so a world's solve runs on ``lanes`` threads instead of one.
SOLVER_LANES = (1, 2, 4, 8, 16, 32)

#: ``"auto"`` gives the fused solver a block of lanes per world (the smallest power of two
#: at least ``njmax``, at most 32) for models of at most ``AUTO_LANES_MAX_NV`` dofs in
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
    if cpu or worlds > AUTO_LANES_MAX_WORLDS or nv > AUTO_LANES_MAX_NV:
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
