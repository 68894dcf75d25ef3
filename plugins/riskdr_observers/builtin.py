"""Built-in observers: additive Gaussian noise, and a fixed delay.

Both run on the host at the plant's rate (every plant step) on float64 arrays; their state
is a value (``observe`` returns a new one). See :class:`riskdr_core.Observer`.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from pydantic import Field

import riskdr_core as rd


class GaussianConfig(rd.PluginConfig):
    qpos_std: float = Field(0.0, ge=0.0, le=1e3,
                            description="standard deviation of the noise on qpos (the "
                                        "model's units: m, rad)")
    qvel_std: float = Field(0.0, ge=0.0, le=1e3,
                            description="standard deviation of the noise on qvel")


@rd.plugin(GaussianConfig, summary="additive Gaussian noise on qpos and qvel, i.i.d. per "
                                   "plant step, seeded by the trial seed")
def gaussian(config: GaussianConfig) -> rd.Observer:
    """Additive Gaussian noise, i.i.d. over plant steps and coordinates.

    The noise of step ``n`` is drawn from ``numpy.random.default_rng((seed, n))``: the same
    trial seed gives the same noise, whatever else the episode does.
    """
    sq, sv = config.qpos_std, config.qvel_std

    def init(seed: int, t: float, qpos: np.ndarray, qvel: np.ndarray) -> tuple[int, int]:
        return (int(seed), 0)

    def observe(state: tuple[int, int], t: float, qpos: np.ndarray, qvel: np.ndarray
                ) -> tuple[tuple[int, int], np.ndarray, np.ndarray]:
        seed, n = state
        rng = np.random.default_rng((seed, n))
        noise = rng.standard_normal(qpos.shape[0] + qvel.shape[0])
        return ((seed, n + 1), qpos + sq * noise[:qpos.shape[0]],
                qvel + sv * noise[qpos.shape[0]:])

    return rd.Observer(name="gaussian", init=init, observe=observe,
                       summary=f"gaussian (qpos_std={sq}, qvel_std={sv})")


class DelayConfig(rd.PluginConfig):
    seconds: float = Field(0.0, ge=0.0, le=10.0,
                           description="the observation is the state of this many seconds "
                                       "ago (the initial state before then)")


@rd.plugin(DelayConfig, summary="the state of a fixed time ago (a delayed sensor)")
def delay(config: DelayConfig) -> rd.Observer:
    """A fixed delay: at time ``t`` the newest state observed at or before ``t - seconds``.

    The state is a tuple of ``(time, qpos, qvel)`` entries, oldest first, holding only what
    the delay still needs.
    """
    lag = config.seconds
    eps = 1e-9

    def init(seed: int, t: float, qpos: np.ndarray, qvel: np.ndarray) -> tuple[Any, ...]:
        return ()

    def observe(state: tuple[Any, ...], t: float, qpos: np.ndarray, qvel: np.ndarray
                ) -> tuple[tuple[Any, ...], np.ndarray, np.ndarray]:
        buf = deque(state)
        buf.append((t, np.array(qpos), np.array(qvel)))
        while len(buf) > 1 and buf[1][0] <= t - lag + eps:
            buf.popleft()  # buf[0] stays the newest entry old enough
        _, q, v = buf[0]
        return tuple(buf), q.copy(), v.copy()

    return rd.Observer(name="delay", init=init, observe=observe,
                       summary=f"delay ({lag} s)")
