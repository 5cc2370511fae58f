"""What the compiled graph searches share."""

from __future__ import annotations

import numpy as np

from numerics.compiled import cached_njit


@cached_njit(nogil=True)
def parent_chain(parent: np.ndarray, goal: int) -> np.ndarray:
    """The nodes from a start to ``goal``'s parent, start first: ``parent[v]`` is v's
    predecessor, -1 at a start, -2 where never reached (then the chain is empty)."""
    if parent[goal] == -2:
        return np.empty(0, np.int64)
    chain = []
    u = parent[goal]
    while u >= 0:
        chain.append(u)
        u = parent[u]
    out = np.empty(len(chain), np.int64)
    for k in range(len(chain)):
        out[k] = chain[len(chain) - 1 - k]
    return out
