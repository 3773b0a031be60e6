"""The real network against the simulated model of the same delay and loss.

Real: ``formation realnet`` (free-running; every robot in its own network namespace behind an
emulated link of one-way delay D and packet loss p, each direction; zenoh over the kernel's TCP).
Model: the deterministic lockstep run, in process, with the delays and losses that path implies
(at dt = 10 ms):

    own measurement -> command -> robot   one link down, one up:   2D  (own_via_network)
    neighbour's state                     robot j -> hub -> robot i: 2D, used one tick later
    reference (pinned robots)             from the hub, used one tick later
    loss on a two-link path               1 - (1 - p)^2, Bernoulli, hold the last message

For each (D, p) it prints how old the inputs were when used (p50 / p99 / max, in ticks) and the
formation error (mean over the second half; the last value). Needs root, iproute2, /dev/net/tun.

    .venv/bin/python benchmarks/realnet_vs_model.py [--duration 10] [--out DIR]
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

from formation.message_path import choose

MESSAGE_PATH = choose()  # an entry point: before the packages are imported

from formation import run_inprocess
from formation.deploy.realnet import realnet_problems, run_realnet
from formation.observe.metrics import consensus_errors, message_ages
from plant import Trace
from scenarios import load_scenario

GRID = [(0.0, 0.0), (5.0, 0.0), (5.0, 0.01), (5.0, 0.05), (20.0, 0.0), (20.0, 0.01)]


def model_overrides(
    scenario_ids: list[str], pinned: list[str], d_ms: float, p: float, dt_s: float
) -> list[str]:
    two = int(round(2 * d_ms / 1e3 / dt_s))
    p2 = 1 - (1 - p) ** 2
    links = [f"{{from='plant', to='{r}', delay={two}, loss={p2:.6g}}}" for r in scenario_ids]
    links += [f"{{from='reference', to='{r}', delay=1, loss={p:.6g}}}" for r in pinned]
    return [
        f"network.delay={two + 1}",
        f"network.loss={p2:.6g}",
        "network.own_via_network=true",
        "network.links=[" + ", ".join(links) + "]",
    ]


def model_ages(tr: Trace) -> dict[str, dict[str, float]]:
    """Age of the newest delivered message at each tick, from the trace's link records."""
    by_stream: dict[tuple[str, str], dict[int, int]] = {}
    for receiver, stream, sent, arrival in tr.links:
        by_stream.setdefault((receiver, stream), {})[int(sent)] = int(arrival)
    groups: dict[str, list[float]] = {"command": [], "neighbours": [], "reference": []}
    ticks = len(tr.t)
    for (_, stream), arr in by_stream.items():
        usable = np.full(ticks, -1)
        for s, a in arr.items():
            if 0 <= a < ticks:
                usable[a] = max(usable[a], s)
        newest = np.maximum.accumulate(usable)
        k = np.arange(ticks)
        ok = newest >= 0
        age = (k - newest)[ok].astype(float)
        name = (
            "command"
            if stream == "measurement"
            else "reference"
            if stream == "reference"
            else "neighbours"
        )
        groups[name].extend(age)
    return {
        n: {
            "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)),
            "max": float(np.max(a)),
        }
        for n, a in groups.items()
        if a
    }


def errors(tr: Trace) -> tuple[float, float]:
    e = consensus_errors(tr)["pattern_m"]
    return float(e[len(e) // 2 :].mean()), float(e[-1])


def fmt(a: dict[str, float] | None) -> str:
    return "-" if not a else f"{a['p50']:g}/{a['p99']:g}/{a['max']:g}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    if problems := realnet_problems():
        print("cannot run: " + "; ".join(problems), file=sys.stderr)
        return 2
    out = a.out or Path(tempfile.mkdtemp(prefix="realnet-"))
    print(
        f"machine: {platform.machine()}, {platform.python_version()}; ch3_consensus, "
        f"{a.duration:g} s, dt = 10 ms; runs in {out}"
    )
    head = (
        "| D ms | loss | real: command age | model | real: neighbour age | model | real: pattern "
        "err mean/last (m) "
        "| model | packets dropped |"
    )
    print(head)
    print("|" + "---|" * 9)
    for d_ms, p in GRID:
        base = load_scenario("ch3_consensus", [f"time.duration_s={a.duration}"])
        real = run_realnet(
            load_scenario("ch3_consensus", [f"time.duration_s={a.duration}", "run.clock=wall"]),
            out / f"real-{d_ms:g}-{p:g}",
            d_ms,
            p,
            seed=1,
        )
        sets = [f"time.duration_s={a.duration}"] + (
            model_overrides(list(base.ids), list(base.graph.pinned), d_ms, p, base.time.dt_s)
            if (d_ms, p) != (0.0, 0.0)
            else ["network.delay=1"]
        )
        model = run_inprocess(load_scenario("ch3_consensus", sets), out / f"model-{d_ms:g}-{p:g}")
        rt, mt = Trace.load(real.run_dir), Trace.load(model.run_dir)
        ra, ma = message_ages(rt), model_ages(mt)
        re, me = errors(rt), errors(mt)
        dropped = real.manifest.get("network_emulator", {}).get("dropped", 0)
        status = "" if real.ok else f" (real run: {real.error})"
        print(
            f"| {d_ms:g} | {p:g} | {fmt(ra.get('command'))} | {fmt(ma.get('command'))} | "
            f"{fmt(ra.get('neighbours'))} "
            f"| {fmt(ma.get('neighbours'))} | {re[0]:.3g} / {re[1]:.3g} | {me[0]:.3g} / "
            f"{me[1]:.3g} | {dropped}{status} |",
            flush=True,
        )
    print(
        "ages: p50/p99/max in ticks of 10 ms; the model's command age is its own-measurement delay "
        "(the loop delay)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
