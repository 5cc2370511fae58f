"""Target assignment (III-F2): a least-cost matching, as OR-Tools promises."""

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from twin.planning.assignment import assign_targets


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 5), st.integers(1, 5)),
              elements=st.floats(0, 1e5, allow_nan=False)))
def test_assignment_is_a_matching_of_least_cost(cost):
    pairs = assign_targets(cost)
    oems = [i for i, _ in pairs]
    targets = [j for _, j in pairs]
    assert len(set(oems)) == len(oems) and len(set(targets)) == len(targets)
    assert len(pairs) == min(cost.shape)
    total = sum(cost[i, j] for i, j in pairs)
    n, m = cost.shape
    best = min(
        sum(cost[i, j] for i, j in zip(rows, cols))
        for rows in itertools.permutations(range(n), min(n, m))
        for cols in [tuple(range(m))] if n >= m
    ) if n >= m else min(
        sum(cost[i, j] for i, j in zip(range(n), cols))
        for cols in itertools.permutations(range(m), n)
    )
    # Costs are rounded to whole micrometres for the solver.
    assert total <= best + min(cost.shape) * 0.5 + 1e-9


def test_unreachable_pairs_are_never_assigned():
    cost = np.array([[np.inf, 5.0], [np.inf, 1.0]])
    pairs = assign_targets(cost)
    assert all(np.isfinite(cost[i, j]) for i, j in pairs)
    assert len(pairs) == 1
