"""The retrieval benches' shared metric: recall@k over ranked database indices (pure numpy)."""

from __future__ import annotations

import numpy as np

__all__ = ["recall_at_k"]


def recall_at_k(ranked: np.ndarray, positives: list[set[int]], k: int) -> float:
    """Fraction of queries with a positive among their first ``k`` ranked database indices.

    ``ranked``: (q, >=k) int database indices, best first; ``positives``: per query the set of correct
    database indices. Queries with no positive are not counted.
    """
    hits = [bool(set(int(i) for i in r[:k]) & pos) for r, pos in zip(ranked, positives, strict=True) if pos]
    return float(np.mean(hits)) if hits else float("nan")
