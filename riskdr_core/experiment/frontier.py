"""Compute-budget frontiers: grid cells that pair K and R at a fixed number of rollouts.

A study's ``[study.budget]`` table spends a fixed number of rollouts per replan,
``K·R``, on tapes or on domains::

    [study.budget]
    rollouts = [2048, 8192]          # K·R per replan, one frontier each
    samples = [32, 64, 128, 256, 512, 1024, 2048]   # K; R = rollouts / K
    nominal = true                   # also the nominal planner (R = 0) at each K

It adds two grid axes, ``planner.samples`` and ``episode.domains``, of which the study
runs only the pairs above (R = 1 where K equals a ``rollouts`` value); any other grid
axis (``risk.name``, ...) multiplies them as usual. Each K must divide every ``rollouts``
value. :func:`budget_pairs` lists the pairs, :func:`budget_axes` the two axes.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field, field_validator

from riskdr_core.errors import ConfigError
from riskdr_core.validation import StrictModel

SAMPLES_AXIS = "planner.samples"
DOMAINS_AXIS = "episode.domains"
BUDGET_AXES = (SAMPLES_AXIS, DOMAINS_AXIS)
"""The grid axes a budget sets, in this order."""

class BudgetSpec(StrictModel):
    """``[study.budget]``: (K, R) pairs at fixed numbers of rollouts ``K·R`` per replan."""

    rollouts: list[int] = Field(
        min_length=1, description="K·R: rollouts per replan (each >= 1), one frontier per "
                                  "value")
    samples: list[int] = Field(
        min_length=1, description="K values (each >= 1); each must divide every `rollouts` "
                                  "value (R = rollouts / K, at least 1)")
    nominal: bool = Field(True, description="also run the nominal planner (R = 0) at each K")

    @field_validator("rollouts", "samples")
    @classmethod
    def _positive(cls, values: list[int]) -> list[int]:
        bad = [v for v in values if v < 1]
        if bad:
            raise ValueError(f"values must be >= 1, got {bad}")
        return values


def budget_pairs(budget: BudgetSpec) -> list[tuple[int, int]]:
    """The ``(K, R)`` pairs of a budget: per ``rollouts`` value P, ``(K, P / K)`` for each
    K in order, then ``(K, 0)`` for each K when ``nominal``.

    Raises:
      ConfigError: a repeated value, or a K that does not divide a ``rollouts`` value (one
        line naming the key and what is allowed).
    """
    for key, values in (("rollouts", budget.rollouts), ("samples", budget.samples)):
        dup = sorted({v for v in values if values.count(v) > 1})
        if dup:
            raise ConfigError(f"study.budget.{key}: repeated values {dup}")
    pairs: list[tuple[int, int]] = []
    for total in budget.rollouts:
        for k in budget.samples:
            if total % k:
                fit = [d for d in budget.samples if total % d == 0]
                hint = (f"; of the given K, {fit} divide it" if fit else
                        "; give K values that divide it, e.g. powers of two")
                raise ConfigError(
                    f"study.budget: K = {k} (study.budget.samples) does not divide the K·R "
                    f"product {total} (study.budget.rollouts), so R = {total}/{k} is not a "
                    f"whole number >= 1; each K must divide every rollouts value{hint}")
            pairs.append((k, total // k))
    if budget.nominal:
        pairs += [(k, 0) for k in budget.samples]
    return list(dict.fromkeys(pairs))


def budget_axes(budget: BudgetSpec, grid: dict[str, Any]) -> list[tuple[str, list[int]]]:
    """The two axes a budget adds, ``[(planner.samples, Ks), (episode.domains, Rs)]`` (Rs
    ascending), after refusing grid axes that set the same fields.

    Raises:
      ConfigError: a bad budget (:func:`budget_pairs`) or a grid axis that overlaps.
    """
    pairs = budget_pairs(budget)
    for path in grid:
        for axis in BUDGET_AXES:
            if path == axis or axis.startswith(path + ".") or path.startswith(axis + "."):
                raise ConfigError(
                    f"study.grid.{path!r}: study.budget sets {SAMPLES_AXIS} (K) and "
                    f"{DOMAINS_AXIS} (R) of every cell; remove this grid axis (give K in "
                    "study.budget.samples) or remove study.budget")
    ks = list(dict.fromkeys(k for k, _ in pairs))
    rs = sorted({r for _, r in pairs})
    return [(SAMPLES_AXIS, ks), (DOMAINS_AXIS, rs)]


def in_budget(budget: BudgetSpec, values: dict[str, Any]) -> bool:
    """Whether a cell's grid values (with both budget axes) are one of the budget's pairs."""
    return (values[SAMPLES_AXIS], values[DOMAINS_AXIS]) in set(budget_pairs(budget))


__all__ = ["BUDGET_AXES", "BudgetSpec", "budget_axes", "budget_pairs", "in_budget"]
