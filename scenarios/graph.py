"""Graph utilities (thesis ch. 1): adjacency, degree, Laplacian, pinning, H = L + B.

Node order is the order of ``ids``. All matrices are numpy float64 arrays. Validating a
scenario needs only the pure-Python part (neighbours, components, pinning coverage): every
controller process loads its scenario, and numpy is imported only where a matrix is built.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]


def adjacency(ids: Sequence[str], edges: Iterable[tuple[str, str]]) -> FloatArray:
    """Symmetric 0/1 adjacency matrix of an undirected graph (a_ii = 0)."""
    import numpy as np

    index = {rid: i for i, rid in enumerate(ids)}
    a = np.zeros((len(ids), len(ids)))
    for u, v in edges:
        if u != v:
            a[index[u], index[v]] = a[index[v], index[u]] = 1.0
    return a


def laplacian(a: FloatArray) -> FloatArray:
    """L = D - A, with D the degree matrix."""
    import numpy as np

    return np.diag(a.sum(axis=1)) - a


def pinning(ids: Sequence[str], pinned: Iterable[str]) -> FloatArray:
    """B = diag(b_i), with b_i = 1 when robot i measures the reference."""
    import numpy as np

    chosen = set(pinned)
    return np.diag([1.0 if rid in chosen else 0.0 for rid in ids])


def components(ids: Sequence[str], edges: Iterable[tuple[str, str]]) -> list[list[str]]:
    """The connected components (breadth-first search), each in the order of ``ids``, ordered
    by their first member."""
    nb = neighbours(ids, edges)
    order = {rid: i for i, rid in enumerate(ids)}
    seen: set[str] = set()
    out: list[list[str]] = []
    for start in ids:
        if start in seen:
            continue
        comp = {start}
        frontier = [start]
        while frontier:
            for j in nb[frontier.pop()]:
                if j not in comp:
                    comp.add(j)
                    frontier.append(j)
        seen |= comp
        out.append(sorted(comp, key=order.__getitem__))
    return out


def unpinned_components(
    ids: Sequence[str], edges: Iterable[tuple[str, str]], pinned: Iterable[str]
) -> list[list[str]]:
    """The components with no pinned robot: L + B is positive definite (lambda_min(L+B) > 0)
    exactly when there are none."""
    chosen = set(pinned)
    return [c for c in components(ids, edges) if not chosen.intersection(c)]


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


def spectra(
    ids: Sequence[str], edges: Iterable[tuple[str, str]], pinned: Iterable[str]
) -> GraphSpectra:
    """Eigenvalues of L and of L + B (symmetric, so real)."""
    import numpy as np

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
