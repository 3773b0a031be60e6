"""Graph utilities against the thesis's Example 1.5 and Lemma 1.6."""

from __future__ import annotations

import numpy as np

from formation.experiments.generate import ring_scenario
from scenarios import graph as graphs
from scenarios import scenario_from_dict

IDS = ["1", "2", "3", "4", "5", "6"]
EDGES = [
    ("1", "2"),
    ("1", "4"),
    ("1", "6"),
    ("2", "3"),
    ("2", "5"),
    ("3", "4"),
    ("3", "5"),
    ("4", "5"),
    ("5", "6"),
]


def test_laplacian_of_example_1_5() -> None:
    lap = graphs.laplacian(graphs.adjacency(IDS, EDGES))
    assert np.allclose(lap.sum(axis=1), 0.0)
    assert list(np.diag(lap)) == [3, 3, 3, 3, 4, 2]
    assert list(lap[2]) == [0, -1, 3, -1, -1, 0]  # the corrected row 3 of the thesis


def test_spectrum_of_h_matches_spec() -> None:
    sp = graphs.spectra(IDS, EDGES, ["1", "4"])
    assert np.allclose(sp.h, [0.268, 1.864, 3.338, 3.732, 4.662, 6.136], atol=1e-3)
    assert abs(sp.laplacian[0]) < 1e-12 and sp.laplacian[1] > 0  # simple zero: connected


def test_disconnected_has_repeated_zero() -> None:
    edges = [("1", "2"), ("3", "4"), ("4", "5"), ("5", "6")]
    sp = graphs.spectra(IDS, edges, ["1"])
    assert sum(abs(x) < 1e-12 for x in sp.laplacian) == 2
    assert sp.lambda_min_h < 1e-12  # the {3,4,5,6} component sees no pinned robot
    assert graphs.components(IDS, edges) == [["1", "2"], ["3", "4", "5", "6"]]
    assert graphs.unpinned_components(IDS, edges, ["1"]) == [["3", "4", "5", "6"]]


def test_pinning_coverage_agrees_with_the_spectrum_of_h() -> None:
    """The loader's pure-Python check (every component has a pinned robot) is the
    lambda_min(L + B) > 0 condition, on every graph of 5 robots with 0..3 pinned."""
    import itertools
    import random

    ids = IDS[:5]
    pairs = list(itertools.combinations(ids, 2))
    rng = random.Random(7)
    for _ in range(300):
        edges = [e for e in pairs if rng.random() < 0.3]
        pinned = rng.sample(ids, rng.randrange(0, 4))
        blind = graphs.unpinned_components(ids, edges, pinned)
        assert (not blind) == (graphs.spectra(ids, edges, pinned).lambda_min_h > 1e-9), (
            edges,
            pinned,
        )
        comps = graphs.components(ids, edges)
        assert sorted(r for c in comps for r in c) == sorted(ids)
        # the multiplicity of L's zero eigenvalue is the number of components
        assert sum(abs(x) < 1e-9 for x in graphs.spectra(ids, edges, pinned).laplacian) == len(
            comps
        )


def test_large_graphs_are_computed_sparse_and_agree_with_dense(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Above DENSE_MAX robots the spectra are the extremes from sparse methods (memory in the
    edges, not robots squared): L's two smallest and its largest, L + B's smallest and largest.
    They match the dense ones, on a ring pinned at one robot and on the generator's ring with
    chords pinned at every third robot, whose spectrum is crowded at its ends."""
    for data in (
        ring_scenario(300, duration_s=0.1, chords=False, pinned=[0]),
        ring_scenario(600, duration_s=0.1),
    ):
        s = scenario_from_dict(data)
        ids, edges, pinned = list(s.ids), list(s.graph.edges), list(s.graph.pinned)
        dense = graphs.spectra(ids, edges, pinned)
        with monkeypatch.context() as m:
            m.setattr(graphs, "DENSE_MAX", 100)
            sparse = graphs.spectra(ids, edges, pinned)
            alone = graphs.lambda_min_h(ids, edges, pinned)  # (the report's)
            assert abs(alone - sparse.lambda_min_h) < 1e-12 * max(alone, 1.0)
        assert len(sparse.laplacian) == 3 and len(sparse.h) == 2 and len(dense.h) == len(ids)
        wanted = (*dense.laplacian[:2], dense.laplacian[-1], dense.h[0], dense.h[-1])
        for got, want in zip((*sparse.laplacian, *sparse.h), wanted):
            assert abs(got - want) < 1e-9 * max(1.0, want), (data["name"], got, want)


def test_the_bisection_finds_the_extreme_eigenvalues_of_a_crowded_spectrum() -> None:
    """Where Lanczos does not converge in its budget (thousands of eigenvalues crowd the ends),
    bisection on definiteness gives the smallest and the largest eigenvalue all the same: to
    1e-10 of the dense ones, on L + B and L of a ring of 1,500 pinned at every third robot and
    of a ring pinned at one robot, and on a matrix with negative eigenvalues."""
    import scipy.sparse as sp

    for data in (
        ring_scenario(1500, duration_s=0.1),
        ring_scenario(400, duration_s=0.1, chords=False, pinned=[0]),
    ):
        s = scenario_from_dict(data)
        lap, h = graphs._sparse_matrices(list(s.ids), list(s.graph.edges), list(s.graph.pinned))
        for m in (h, -h, lap - 2.5 * sp.identity(lap.shape[0], format="csc")):
            want = np.linalg.eigvalsh(m.toarray())[0]
            got = graphs._bisected_lowest(m.tocsc(), *graphs._gershgorin(m))
            assert abs(got - want) <= 1e-10 * max(abs(want), 1.0), (data["name"], got, want)


def test_generated_geometric_graphs_have_mean_degree_six_at_every_size(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The radius counts the square's edges: small and large formations get the same degree,
    and each connected part has a pinned robot, so that every one loads and can converge."""
    import json

    from formation.experiments.generate import geometric_scenario
    from scenarios import load_scenario

    for n in (30, 100, 1000, 3000):
        data = geometric_scenario(n)
        degree = 2 * len(data["graph"]["edges"]) / n
        assert 5.4 < degree < 6.6, (n, degree)
        path = tmp_path / f"g{n}.json"
        path.write_text(json.dumps(data))
        s = load_scenario(path)  # (it refuses a graph with an unpinned part)
        assert len(s.ids) == n


def test_a_large_ring_s_small_eigenvalue_is_printed_not_rounded_to_zero() -> None:
    """A ring of 1,000 pinned at two robots converges, slowly: lambda_min(L + B) is 3.9e-05,
    which four decimals would print as 0.0000, the figure of a graph that never converges; the
    Laplacian's zero (rounding beside the largest eigenvalue) stays 0.0000."""
    from scenarios.graph import shown

    s = scenario_from_dict(ring_scenario(1000, duration_s=0.1, chords=False, pinned=[0, 500]))
    sp = graphs.spectra(s.ids, s.graph.edges, s.graph.pinned)
    top = max(sp.h)
    assert shown(sp.lambda_min_h, top) == "3.89e-05"
    assert shown(sp.laplacian[0], top) == "0.0000" and abs(sp.laplacian[0]) < 1e-12
    assert shown(0.26794919, top) == "0.2679" and shown(4.2360679, top) == "4.2361"
