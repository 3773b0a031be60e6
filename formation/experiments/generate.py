"""Generated scenarios for scaling studies, as raw scenario data (as if read from TOML), law
3.A and the chapter-3 reference:

- ``ring_scenario(n)``: robots on a circle at their pattern slot plus a small deterministic
  offset; robot i linked to i+1 and i+2 (mod n) (``chords=False``: to i+1 only); every third
  robot pinned (or the ``pinned`` ones);
- ``geometric_scenario(n)``: a random geometric graph of mean degree 6 at every n: robots drawn
  in a square (from the seed), linked when closer than the radius whose expected degree, the
  square's edges counted, is 6; one robot of each connected part pinned; each robot's slot is
  where it was drawn.
"""

from __future__ import annotations

import math
from typing import Any


def ring_scenario(
    n: int,
    duration_s: float = 5.0,
    dt_s: float = 0.01,
    radius_m: float | None = None,
    chords: bool = True,
    pinned: list[int] | None = None,
) -> dict[str, Any]:
    if n < 3:
        raise ValueError("a ring needs at least 3 robots")
    radius = radius_m if radius_m is not None else max(2.0, 0.35 * n)
    robots = []
    for i in range(n):
        a = 2 * math.pi * i / n
        ox, oy = radius * math.cos(a), radius * math.sin(a)
        robots.append(
            {
                "id": f"r{i + 1}",
                "initial": [
                    ox - 0.5 + 0.1 * math.sin(3.1 * i),
                    oy + 0.1 * math.cos(1.7 * i),
                    0.2 * math.sin(i),
                ],
                "offset": [ox, oy],
            }
        )
    edges, seen = [], set()
    for i in range(n):
        for step in (1, 2) if chords else (1,):
            j = (i + step) % n
            e = sorted((i, j))
            if (e[0], e[1]) not in seen and i != j:
                seen.add((e[0], e[1]))
                edges.append(e)
    return {
        "name": f"ring_{n}",
        "description": f"{n} robots on a ring{' with chords' if chords else ''} (generated)",
        "seed": 0,
        "time": {"dt_s": dt_s, "duration_s": duration_s, "substeps": 1},
        "robot": {"model": "kinematic", "d_m": 0.2},
        "controller": {"law": "agents.laws:SmoothConsensus", "alpha": 1.0},
        "reference": {
            "initial": [0.0, 0.0, 0.0],
            "v": {"profile": "constant", "value": 1.0},
            "w": {"profile": "sinusoid", "amplitude": 0.1, "omega_radps": 0.1},
        },
        "graph": {
            "edges": [[f"r{a + 1}", f"r{b + 1}"] for a, b in edges],
            "pinned": [f"r{i + 1}" for i in (range(0, n, 3) if pinned is None else pinned)],
        },
        "robots": robots,
        "run": {"start_timeout_s": 60.0, "tick_timeout_s": 10.0},
    }


def _unit_square_radius(n: int, mean_degree: float) -> float:
    """The radius r in a unit square whose expected degree (n - 1) * P(two uniform points are
    closer than r) is ``mean_degree``, where P = pi r^2 - 8/3 r^3 + r^4 / 2 (r <= 1): the edges
    counted, so that small formations get the degree large ones do. Bisection; sqrt(2) (every
    pair linked) where n is too small for that degree."""
    if n < 2 or mean_degree >= (n - 1) * (math.pi - 8 / 3 + 0.5):
        return math.sqrt(2.0)
    lo, hi = 0.0, 1.0
    for _ in range(60):
        r = (lo + hi) / 2
        if (n - 1) * (math.pi * r * r - 8 / 3 * r**3 + r**4 / 2) < mean_degree:
            lo = r
        else:
            hi = r
    return (lo + hi) / 2


def geometric_scenario(
    n: int, mean_degree: float = 6.0, seed: int = 0, duration_s: float = 5.0, dt_s: float = 0.01
) -> dict[str, Any]:
    """A random geometric graph of ``n`` robots (see the module's docstring), built in time
    linear in n (a grid of cells one radius wide)."""
    import random

    rng = random.Random(seed)
    side = math.sqrt(n) * 1.5  # metres: robots about 1.5 m apart
    radius = side * _unit_square_radius(n, mean_degree)
    points = [(rng.uniform(0, side), rng.uniform(0, side)) for _ in range(n)]
    cells: dict[tuple[int, int], list[int]] = {}
    for i, (x, y) in enumerate(points):
        cells.setdefault((int(x // radius), int(y // radius)), []).append(i)
    edges = []
    for i, (x, y) in enumerate(points):
        cx, cy = int(x // radius), int(y // radius)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for j in cells.get((cx + dx, cy + dy), ()):
                    if j > i and math.hypot(points[j][0] - x, points[j][1] - y) < radius:
                        edges.append((i, j))
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in edges:
        parent[root(i)] = root(j)
    pinned = sorted({root(i) for i in range(n)})
    data = ring_scenario(n, duration_s, dt_s)
    data["name"] = f"geometric_{n}"
    data["description"] = f"{n} robots, a random geometric graph of mean degree {mean_degree:g}"
    data["seed"] = seed
    for i, r in enumerate(data["robots"]):
        x, y = points[i]
        r["offset"] = [x - side / 2, y - side / 2]
        r["initial"] = [x - side / 2 - 0.5, y - side / 2, 0.0]
    data["graph"] = {
        "edges": [[f"r{a + 1}", f"r{b + 1}"] for a, b in edges],
        "pinned": [f"r{i + 1}" for i in pinned],
    }
    return data
