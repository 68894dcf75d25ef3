"""Built-in SPC update weights (``riskdr.weights``) and algorithms (``riskdr.spc``).

Python API::

    from riskdr_spc import make_weighted, make_mppi
    from riskdr_spc.weights import make_softmax
    algo = make_weighted(make_softmax(0.1), sigma=0.3)       # Eq. (3) with any g
    state = algo.init(mean, algo.params)                      # mean (n, nu)
    samples = algo.ask(key, state, algo.params, 64)           # (64, n, nu), [0] == mean
    state, info = algo.tell(state, samples, scores, algo.params)   # scores (64,)
"""

from riskdr_spc.algorithms import (
    default_tx,
    make_cem,
    make_mppi,
    make_predictive_sampling,
    make_weighted,
)
from riskdr_spc.weights import make_best, make_elite, make_softmax

__all__ = [
    "default_tx",
    "make_best",
    "make_cem",
    "make_elite",
    "make_mppi",
    "make_predictive_sampling",
    "make_softmax",
    "make_weighted",
]
