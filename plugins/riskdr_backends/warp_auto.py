"""The ``"auto"`` policy of the fused smooth-dynamics stages and contact rows, shared by the
backend's config
(:mod:`riskdr_backends.warp_backend`, which needs no MuJoCo Warp) and the engine."""

#: ``"auto"`` turns the fused smooth-dynamics stages (position, velocity, tail) on up to this
#: many dofs. Each runs one thread per world through the model's bodies and dofs in
#: sequence, where MuJoCo Warp's kernels spread them over more threads. On an H200 they
#: are faster at nv = 5 (pusht: 13.9 against 14.9 ms per R = 16 replan; pivot: 15.8
#: against 18.6 ms) and slower at nv = 15 (cube_rotate: 47.4 against 38.2 ms; R = 64: 55.0
#: against 45.8 ms). Between the two sizes it is not measured. The fused contact rows (one
#: thread per contact, its rows over every dof in sequence) inherit the cut-off: measured
#: faster at nv = 5 (pusht: 14.31 against 14.95 ms per R = 16 replan), not above.
AUTO_FUSED_MAX_NV = 8
