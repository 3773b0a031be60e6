"""Generated scenarios for scaling studies: N robots on a circle, a ring with chords.

``ring_scenario(n)`` returns raw scenario data (as if read from TOML): robots at their pattern
slot plus a small deterministic offset, a graph where robot i links to i+1 and i+2 (mod n),
every third robot pinned, law 3.A, the chapter-3 reference.
"""

from __future__ import annotations

import math
from typing import Any


def ring_scenario(
    n: int, duration_s: float = 5.0, dt_s: float = 0.01, radius_m: float | None = None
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
    edges = []
    for i in range(n):
        for step in (1, 2):
            j = (i + step) % n
            e = sorted((i, j))
            if e not in edges and i != j:
                edges.append(e)
    return {
        "name": f"ring_{n}",
        "description": f"{n} robots on a ring with chords (generated)",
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
            "pinned": [f"r{i + 1}" for i in range(0, n, 3)],
        },
        "robots": robots,
        "run": {"start_timeout_s": 60.0, "tick_timeout_s": 10.0},
    }
