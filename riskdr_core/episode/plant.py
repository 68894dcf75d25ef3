"""The true model on the host: native MuJoCo state vectors and one executed period.

Shared by the host episode (:mod:`riskdr_core.episode.host`) and the realtime episode
(:mod:`riskdr_core.episode.realtime`). A plant state is MuJoCo's ``mjSTATE_INTEGRATION``
vector (time, qpos, qvel, act, warm start, ...), a NumPy array: carries are values.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np

from riskdr_core.episode.core import MAX_STATE
from riskdr_core.spc import domains

_UNSTABLE = ("mjWARN_BADQACC", "mjWARN_BADQPOS", "mjWARN_BADQVEL")


def integration_kind() -> int:
    """MuJoCo's ``mjSTATE_INTEGRATION`` state signature."""
    import mujoco

    return mujoco.mjtState.mjSTATE_INTEGRATION.value


def initial_state(model: Any, qpos: Any, qvel: Any) -> np.ndarray:
    """The state vector of ``model`` at ``qpos (nq,)``, ``qvel (nv,)`` (float64)."""
    import mujoco

    d = mujoco.MjData(model)
    d.qpos[:] = np.asarray(qpos, np.float64)
    d.qvel[:] = np.asarray(qvel, np.float64)
    kind = integration_kind()
    data = np.empty(mujoco.mj_stateSize(model, kind))
    mujoco.mj_getState(model, d, data, kind)
    return data


def split_state(model: Any, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Views of ``qpos (nq,)`` and ``qvel (nv,)`` in a state vector of ``model``."""
    nq, nv = model.nq, model.nv
    return data[1:1 + nq], data[1 + nq:1 + nq + nv]


def true_plant(exec_model: Any, theta: dict[str, Any]) -> Any:
    """A copy of the nominal exec-timestep ``MjModel`` with θ* applied."""
    return domains.apply_theta(copy.copy(exec_model),
                               {k: np.asarray(v) for k, v in theta.items()})


def diverged_data(d: Any) -> bool:
    """Whether MuJoCo flagged ``MjData`` ``d`` unstable since its last reset.

    MuJoCo resets the data (and warns) on a non-finite or huge acceleration, position or
    velocity; the reset state looks healthy, so the warning counters are the record.
    """
    import mujoco

    return any(d.warning[int(getattr(mujoco.mjtWarning, w))].number > 0 for w in _UNSTABLE)


def run_period(m: Any, d: Any, data: np.ndarray, u: np.ndarray,
               after_step: Callable[[int, Any], None] | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Step ``m`` from the state vector ``data`` with controls ``u (E, nu)``, in the
    scratch ``MjData`` ``d`` (reset first, so its warnings are this period's).

    ``after_step(t, d)``, if given, is called after step ``t``. Returns the new state
    vector, the states *before* each step ``(E, nq)``, ``(E, nv)`` and whether the physics
    diverged (MuJoCo's instability warnings, a non-finite or a huge state).
    """
    import mujoco

    kind = integration_kind()
    mujoco.mj_resetData(m, d)
    mujoco.mj_setState(m, d, data, kind)
    E = u.shape[0]
    qs = np.empty((E, m.nq))
    vs = np.empty((E, m.nv))
    for t in range(E):
        qs[t] = d.qpos
        vs[t] = d.qvel
        d.ctrl[:] = u[t]
        mujoco.mj_step(m, d)
        if after_step is not None:
            after_step(t, d)
    out = np.empty_like(data)
    mujoco.mj_getState(m, d, out, kind)
    bad = diverged_data(d) or not np.all(np.isfinite(out)) or (
        np.max(np.abs(out[1:1 + m.nq + m.nv]), initial=0.0) >= MAX_STATE)
    return out, qs, vs, bool(bad)


__all__ = ["diverged_data", "initial_state", "integration_kind", "run_period",
           "split_state", "true_plant"]
