"""Graph utilities (thesis ch. 1): adjacency, degree, Laplacian, pinning, H = L + B.

Node order is the order of ``ids``. All matrices are numpy float64 arrays.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def adjacency(ids: Sequence[str], edges: Iterable[tuple[str, str]]) -> FloatArray:
    """Symmetric 0/1 adjacency matrix of an undirected graph (a_ii = 0)."""
    index = {rid: i for i, rid in enumerate(ids)}
    a = np.zeros((len(ids), len(ids)))
    for u, v in edges:
        if u != v:
            a[index[u], index[v]] = a[index[v], index[u]] = 1.0
    return a


def laplacian(a: FloatArray) -> FloatArray:
    """L = D - A, with D the degree matrix."""
    return np.diag(a.sum(axis=1)) - a


def pinning(ids: Sequence[str], pinned: Iterable[str]) -> FloatArray:
    """B = diag(b_i), with b_i = 1 when robot i measures the reference."""
    chosen = set(pinned)
    return np.diag([1.0 if rid in chosen else 0.0 for rid in ids])


def is_connected(a: FloatArray) -> bool:
    """True when the undirected graph of ``a`` is connected (breadth-first search)."""
    n = a.shape[0]
    if n == 0:
        return False
    seen = {0}
    frontier = [0]
    while frontier:
        i = frontier.pop()
        for j in np.nonzero(a[i])[0]:
            if int(j) not in seen:
                seen.add(int(j))
                frontier.append(int(j))
    return len(seen) == n


def components(ids: Sequence[str], a: FloatArray) -> list[list[str]]:
    """The connected components, as lists of ids."""
    left = set(range(len(ids)))
    out: list[list[str]] = []
    while left:
        start = min(left)
        comp = {start}
        frontier = [start]
        while frontier:
            i = frontier.pop()
            for j in np.nonzero(a[i])[0]:
                if int(j) not in comp:
                    comp.add(int(j))
                    frontier.append(int(j))
        left -= comp
        out.append([ids[i] for i in sorted(comp)])
    return out


@dataclass(frozen=True, slots=True)
class GraphSpectra:
    """Eigenvalues (ascending) of L and, when some robot is pinned, of H = L + B."""

    laplacian: tuple[float, ...]
    h: tuple[float, ...]

    @property
    def lambda_min_h(self) -> float:
        return self.h[0] if self.h else 0.0

    @property
    def lambda_max_h(self) -> float:
        return self.h[-1] if self.h else 0.0


def spectra(ids: Sequence[str], edges: Iterable[tuple[str, str]], pinned: Iterable[str]) -> GraphSpectra:
    """Eigenvalues of L and of L + B (symmetric, so real)."""
    edges = list(edges)
    a = adjacency(ids, edges)
    lap = laplacian(a)
    h = lap + pinning(ids, pinned)
    return GraphSpectra(
        laplacian=tuple(float(x) for x in np.linalg.eigvalsh(lap)),
        h=tuple(float(x) for x in np.linalg.eigvalsh(h)),
    )


def neighbours(ids: Sequence[str], edges: Iterable[tuple[str, str]]) -> dict[str, tuple[str, ...]]:
    """Each robot's neighbours, in the order of ``ids``."""
    nb: dict[str, set[str]] = {rid: set() for rid in ids}
    for u, v in edges:
        if u != v:
            nb[u].add(v)
            nb[v].add(u)
    order = {rid: i for i, rid in enumerate(ids)}
    return {rid: tuple(sorted(s, key=order.__getitem__)) for rid, s in nb.items()}
