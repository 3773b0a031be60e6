"""Graph utilities (thesis ch. 1): adjacency, degree, Laplacian, pinning, H = L + B.

Node order is the order of ``ids``. All matrices are numpy float64 arrays. Validating a
scenario needs only the pure-Python part (neighbours, components, pinning coverage): every
controller process loads its scenario, and numpy is imported only where a matrix is built.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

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


DENSE_MAX = 2000  # above this many robots the spectra are computed sparse, the extremes only


def shown(x: float, scale: float = 1.0) -> str:
    """An eigenvalue as ``formation check`` and the report print it: four decimals, or three
    significant digits below 0.001 (a ring of 1,000's lambda_min(L + B) is 3.9e-05, not 0), and 0
    for what is zero to rounding beside ``scale`` (the largest eigenvalue)."""
    if abs(x) <= 1e-12 * max(abs(scale), 1.0):
        return f"{0.0:.4f}"
    return f"{x:.4f}" if abs(x) >= 1e-3 else f"{x:.3g}"


def spectra(
    ids: Sequence[str], edges: Iterable[tuple[str, str]], pinned: Iterable[str]
) -> GraphSpectra:
    """Eigenvalues of L and of L + B (symmetric, so real): all of them up to ``DENSE_MAX``
    robots; above, only L's two smallest and largest and L + B's smallest and largest (sparse:
    memory in the number of edges, not robots squared)."""
    import numpy as np

    edges = list(edges)
    pinned = list(pinned)
    if len(ids) > DENSE_MAX:
        return _sparse_spectra(ids, edges, pinned)
    a = adjacency(ids, edges)
    lap = laplacian(a)
    h = lap + pinning(ids, pinned)
    return GraphSpectra(
        laplacian=tuple(float(x) for x in np.linalg.eigvalsh(lap)),
        h=tuple(float(x) for x in np.linalg.eigvalsh(h)),
    )


def _sparse_adjacency(ids: Sequence[str], edges: Sequence[tuple[str, str]]) -> Any:
    """The adjacency matrix as a scipy CSR matrix (memory in the number of edges)."""
    import numpy as np
    import scipy.sparse as sp  # type: ignore[import-untyped]

    index = {r: i for i, r in enumerate(ids)}
    rows = [index[u] for u, v in edges] + [index[v] for u, v in edges]
    cols = [index[v] for u, v in edges] + [index[u] for u, v in edges]
    n = len(ids)
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))


SWEEP_MIN = 256  # robots: below this many, a run's objects fit in the cache whatever the order
LOCAL_SPAN = 16  # places: neighbours this close together in the order share the cache already


def sweep_order(ids: Sequence[str], edges: Iterable[tuple[str, str]]) -> list[int]:
    """The order in which a run in one process goes through its robots each tick (indices
    into ``ids``): one that keeps graph neighbours close together, so that what a robot's
    messages touch of its neighbours' objects is still in the processor's cache when it is
    touched again. The order of ``ids`` where it already does that (a ring, a chain, a grid
    numbered row by row) or where the formation is small; otherwise the reverse Cuthill-McKee
    order (neighbours a few places apart in a random geometric graph numbered at random,
    rather than a third of the formation). The order changes nothing a run computes (lockstep
    takes each message by its tick, whatever the order it arrives in), only its speed."""
    n = len(ids)
    numbered = list(range(n))
    if n < SWEEP_MIN:
        return numbered
    index = {r: i for i, r in enumerate(ids)}
    edges = [(u, v) for u, v in edges if u != v]
    pairs = [(index[u], index[v]) for u, v in edges]
    if not pairs:
        return numbered
    # the mean distance in the order between a robot and its neighbours
    as_numbered = sum(abs(a - b) for a, b in pairs) / len(pairs)
    if as_numbered <= LOCAL_SPAN:
        return numbered
    import numpy as np
    from scipy.sparse.csgraph import reverse_cuthill_mckee  # type: ignore[import-untyped]

    order = reverse_cuthill_mckee(_sparse_adjacency(ids, edges), symmetric_mode=True)
    place = np.empty(n, dtype=np.int64)
    place[order] = np.arange(n)
    a, b = np.array(pairs).T
    if float(np.abs(place[a] - place[b]).mean()) > as_numbered / 2:
        return numbered
    return [int(i) for i in order]


def lambda_min_h(
    ids: Sequence[str], edges: Iterable[tuple[str, str]], pinned: Iterable[str]
) -> float:
    """The smallest eigenvalue of L + B alone (what the consensus law's decay rate follows; the
    report needs no other), dense up to ``DENSE_MAX`` robots, sparse above."""
    import numpy as np

    edges, pinned = list(edges), list(pinned)
    if len(ids) <= DENSE_MAX:
        h = laplacian(adjacency(ids, edges)) + pinning(ids, pinned)
        return float(np.linalg.eigvalsh(h)[0])
    _, h = _sparse_matrices(ids, edges, pinned)
    return _lowest(h)


def _sparse_matrices(
    ids: Sequence[str], edges: Sequence[tuple[str, str]], pinned: Sequence[str]
) -> tuple[Any, Any]:
    """L and L + B as sparse (CSC) matrices."""
    import numpy as np
    import scipy.sparse as sp

    index = {r: i for i, r in enumerate(ids)}
    adj = _sparse_adjacency(ids, edges)
    lap = sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj
    b = np.zeros(len(ids))
    b[[index[r] for r in pinned]] = 1.0
    return lap.tocsc(), (lap + sp.diags(b)).tocsc()


def _sparse_spectra(
    ids: Sequence[str], edges: Sequence[tuple[str, str]], pinned: Sequence[str]
) -> GraphSpectra:
    """L's two smallest eigenvalues (0 and the algebraic connectivity) and its largest; L + B's
    smallest and largest."""
    from scipy.sparse.linalg import eigsh  # type: ignore[import-untyped]

    lap, h = _sparse_matrices(ids, edges, pinned)
    # a Laplacian's smallest eigenvalues lie apart relative to their size: shift-invert just
    # below zero finds them in a few steps
    low = eigsh(lap, k=2, sigma=-1e-6, which="LM", return_eigenvectors=False)
    return GraphSpectra(
        laplacian=(*sorted(float(x) for x in low), -_lowest(-lap)),
        h=(_lowest(h), -_lowest(-h)) if pinned else (),
    )


def _lowest(m: Any) -> float:
    """The smallest eigenvalue of the sparse symmetric ``m``: by shift-invert Lanczos (eigsh)
    just below Gershgorin's bound where that converges within 20 restarts (a geometric graph of
    10,000: 0.05-0.1 s), otherwise by ``_bisected_lowest``. Lanczos takes as many steps as the
    spectrum is crowded at the end sought: on a ring of 10,000 pinned at every third robot, it
    took 17 s to converge for L + B's smallest eigenvalue and 21 s for L's largest."""
    from scipy.sparse.linalg import ArpackNoConvergence, eigsh

    lo, scale = _gershgorin(m)
    try:
        found = eigsh(
            m,
            k=1,
            sigma=lo - 1e-9 * scale - 1e-12,
            which="LM",
            maxiter=20,
            return_eigenvectors=False,
        )
    except ArpackNoConvergence:
        return _bisected_lowest(m, lo, scale)
    return float(found[0])


def _gershgorin(m: Any) -> tuple[float, float]:
    """Gershgorin's lower bound on the eigenvalues of ``m``, and the largest absolute row sum."""
    import numpy as np

    d = m.diagonal()
    off = np.asarray(abs(m).sum(axis=1)).ravel() - np.abs(d)
    return float((d - off).min()), float((np.abs(d) + off).max())


def _bisected_lowest(m: Any, lo: float, scale: float) -> float:
    """The smallest eigenvalue of the sparse symmetric ``m`` by bisection on whether m - s I is
    positive definite (exactly when s is below it), to 1e-10 of its size (or 1e-15 of m's):
    some 35 sparse factorisations whatever the spectrum (0.2-0.4 s at 10,000 robots). It starts
    between Gershgorin's bound and the smallest Ritz value of a few Lanczos steps (never below
    the eigenvalue), so that m - s I is never far from definite, where a factorisation that
    never pivots off the diagonal stays as sparse as m. ``lo`` and ``scale``: ``_gershgorin``'s
    bound and row sum."""
    import scipy.sparse as sp

    atol = 1e-15 * scale
    hi = min(float(m.diagonal().min()), _ritz_lowest(m)) + atol
    eye = sp.identity(m.shape[0], format="csc")
    while hi - lo > max(1e-10 * max(abs(lo), abs(hi)), atol):
        mid = 0.5 * (lo + hi)
        if _definite((m - mid * eye).tocsc()):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _ritz_lowest(m: Any, steps: int = 40) -> float:
    """The smallest Ritz value of ``steps`` Lanczos steps on ``m`` from a fixed random start: at
    or above m's smallest eigenvalue (to rounding), and near it."""
    import numpy as np
    from scipy.linalg import eigvalsh_tridiagonal  # type: ignore[import-untyped]

    q = np.random.default_rng(0).standard_normal(m.shape[0])
    q /= np.linalg.norm(q)
    q_prev = np.zeros_like(q)
    alphas: list[float] = []
    betas: list[float] = []
    beta = 0.0
    for _ in range(min(steps, m.shape[0])):
        w = m @ q - beta * q_prev
        alpha = float(q @ w)
        w -= alpha * q
        alphas.append(alpha)
        beta = float(np.linalg.norm(w))
        if beta <= 1e-12 * max(abs(alpha), 1.0):
            break
        betas.append(beta)
        q_prev, q = q, w / beta
    return float(eigvalsh_tridiagonal(np.array(alphas), np.array(betas[: len(alphas) - 1]))[0])


def _definite(m: Any) -> bool:
    """Whether the sparse symmetric ``m`` is positive definite: its symmetric factorisation with
    every pivot on the diagonal (SuperLU told never to pivot off it) has only positive pivots.
    A positive definite matrix never needs another pivot; one it had to take, or a factor found
    singular, says it is not."""
    import numpy as np
    from scipy.sparse.linalg import splu

    try:
        lu = splu(
            m,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
    except RuntimeError:  # (exactly singular)
        return False
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return False
    return bool((lu.U.diagonal() > 0).all())


def neighbours(ids: Sequence[str], edges: Iterable[tuple[str, str]]) -> dict[str, tuple[str, ...]]:
    """Each robot's neighbours, in the order of ``ids``, as the strings of ``ids`` themselves
    (one object a robot, not one an edge: a run reads a robot's id where its neighbours name
    it, from one place)."""
    nb: dict[str, set[int]] = {rid: set() for rid in ids}
    order = {rid: i for i, rid in enumerate(ids)}
    for u, v in edges:
        if u != v:
            nb[u].add(order[v])
            nb[v].add(order[u])
    return {rid: tuple(ids[i] for i in sorted(s)) for rid, s in nb.items()}
