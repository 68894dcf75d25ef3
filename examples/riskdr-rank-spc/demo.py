"""Tutorial "Write an SPC algorithm plugin": the plugin on a toy risk-aware problem.

No physics: the "rollout" of a tape U (n knots x nu) in domain r is the cost
J(U; θ_r) = |U − U* − ε_r|², with random target shifts ε_r (the domains). Each iteration
samples K tapes (ask), scores them with a risk operator over the R domains, and updates the
nominal tape (tell) — Algorithm 1 without the simulator. Run after
`pip install ./examples/riskdr-rank-spc`:

    python examples/riskdr-rank-spc/demo.py
"""

import argparse

import jax
import jax.numpy as jnp

import riskdr_core as rd


def solve(algo, risk, key, iterations, K, R, n=6, nu=2):
    k_target, k_domains, k_plan = jax.random.split(key, 3)
    target = jax.random.uniform(k_target, (n, nu), minval=-1, maxval=1)
    shifts = 0.3 * jax.random.normal(k_domains, (R, n, nu))

    def costs(samples):  # (K, n, nu) -> (K, R)
        diff = samples[:, None] - target[None, None] - shifts[None]
        return jnp.sum(diff ** 2, axis=(-1, -2))

    def step(state, k):
        samples = algo.ask(k, state, algo.params, K)
        scores = risk(costs(samples))
        state, _ = algo.tell(state, samples, scores, algo.params)
        return state, risk(costs(state.mean[None]))[0]

    state = algo.init(jnp.zeros((n, nu)), algo.params)
    first = risk(costs(state.mean[None]))[0]
    _, trace = jax.lax.scan(step, state, jax.random.split(k_plan, iterations))
    return float(first), trace


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--domains", type=int, default=8)
    args = ap.parse_args()

    names = {i.name: i.distribution for i in rd.available("spc")}
    print("spc plugins:", ", ".join(f"{n} ({d})" for n, d in sorted(names.items())))
    risk = rd.load("risk", "cvar", alpha=0.25)
    algos = {"rank_weighted": rd.load("spc", "rank_weighted", sigma=0.2),
             "weighted[log_rank]": rd.load("spc", "weighted", weight="log_rank", sigma=0.2),
             "predictive_sampling": rd.load("spc", "predictive_sampling", sigma=0.2),
             "mppi": rd.load("spc", "mppi", sigma=0.2, temperature=0.1)}
    key = jax.random.PRNGKey(0)
    for name, algo in algos.items():
        first, trace = solve(algo, risk, key, args.iterations, args.samples, args.domains)
        last = float(trace[-1])
        print(f"{name:>20s}: CVaR cost {first:7.3f} -> {last:7.3f}")
        assert last < first, f"{name} did not improve the nominal tape"

    # The weights depend on the order of the scores only: a monotone transform of the
    # costs leaves them unchanged.
    g = rd.load("weights", "log_rank", elite_fraction=0.25)
    s = jax.random.normal(key, (16,))
    assert jnp.allclose(g(s), g(jnp.exp(3 * s) + 1.0))
    print("log_rank weights are invariant to monotone transforms of the scores")


if __name__ == "__main__":
    main()
