"""Instructions per tick of one controller and of the plant: ours, the codec floor, the floor.

Wall-clock rates on a shared machine drift by 20 % or more within an hour; instruction counts
do not. Each figure runs a generated ring of ``--size`` robots in the processes layout (and the
floors of bench_processes.py on the same graph) with one process under ``valgrind
--tool=callgrind`` (the others at full speed), twice: ``--ticks`` and three times as many. The
difference of the two totals over the difference of the ticks is that process's instructions
per tick, start-up and shut-down cancelled. The controller measured is r5 (not pinned: one
measurement, its neighbours' shared states, two puts per tick).

    python benchmarks/count_instructions.py [--size 24] [--ticks 200] [--roles agent plant]
                                            [--kinds ours]

Needs valgrind (Debian's package). Open an output with ``callgrind_annotate`` (``--keep DIR``
keeps them) to see where the instructions go, function by function. About a minute per run of
a controller, two for the plant at 24 robots. numpy's BLAS runs one thread here (in every
process of the run): a pool's threads spin under valgrind, which slows time fifty-fold, and
would add to a count instructions that are not the run's.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # (before numpy: this process's and its children's)

from bench_processes import MESSAGE_PATH, floor  # (first: it chooses the message path)

from formation import ring_scenario, run_processes
from formation.run.processes import Instrument
from scenarios import Scenario, build_scenario

VICTIM = {"agent": "agent-r5", "plant": "plant"}
KINDS = ("ours", "codec floor", "floor")


def scenario(n: int, ticks: int) -> Scenario:
    raw = ring_scenario(n, duration_s=ticks * 0.01)
    raw["run"] = {
        "start_timeout_s": 300.0,
        "tick_timeout_s": 60.0,
    }  # a process under valgrind is ~50x slower
    return build_scenario(raw, f"ring_{n}")


def total(path: Path) -> int:
    m = re.search(r"^(?:summary|totals): (\d+)", path.read_text(), re.MULTILINE)
    if m is None:
        raise RuntimeError(f"{path}: no totals (did the process end cleanly?)")
    return int(m.group(1))


def count(kind: str, role: str, n: int, ticks: int, out: Path) -> int:
    """Instructions of ``role``'s process over a run of ``ticks`` ticks of ``kind``."""
    path = out / f"{kind}-{role}-{ticks}.callgrind"
    wrap = {
        VICTIM[role]: [
            "valgrind",
            "--tool=callgrind",
            "--dump-instr=no",
            f"--callgrind-out-file={path}",
        ]
    }
    sc = scenario(n, ticks)
    if kind == "ours":
        with tempfile.TemporaryDirectory() as tmp:
            r = run_processes(sc, Path(tmp) / "run", quiet=True, instrument=Instrument(wrap=wrap))
        if not r.ok:
            raise RuntimeError(r.error)
    else:
        floor(sc, sc.time.ticks, codec=kind == "codec floor", wrap=wrap)
    return total(path)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--size", type=int, default=24, help="robots of the ring (at least 6)")
    ap.add_argument(
        "--ticks",
        type=int,
        default=200,
        help="the shorter run; the longer one is three times as long",
    )
    ap.add_argument("--roles", nargs="+", choices=sorted(VICTIM), default=["agent", "plant"])
    ap.add_argument(
        "--kinds",
        nargs="+",
        choices=KINDS,
        default=list(KINDS),
        help="what to count (the floors do not change with this project's code)",
    )
    ap.add_argument(
        "--keep", type=Path, default=None, help="keep the callgrind outputs in this directory"
    )
    args = ap.parse_args()
    if shutil.which("valgrind") is None:
        sys.exit("count_instructions: needs valgrind (apt install valgrind)")
    if args.size < 6:
        sys.exit("count_instructions: --size must be at least 6 (r5 must not be pinned)")
    out = args.keep or Path(tempfile.mkdtemp(prefix="callgrind-"))
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"ring of {args.size}, message path {MESSAGE_PATH}; instructions per tick, runs of "
        f"{args.ticks} and {3 * args.ticks} ticks"
    )
    kinds = [k for k in KINDS if k in args.kinds]
    print(f"{'process':<22}" + "".join(f"{k:>14}" for k in kinds))
    for role in args.roles:
        row = []
        for kind in kinds:
            short, long = (
                count(kind, role, args.size, t, out) for t in (args.ticks, 3 * args.ticks)
            )
            row.append((long - short) / (2 * args.ticks))
        print(f"{VICTIM[role]:<22}" + "".join(f"{x:>14.0f}" for x in row), flush=True)
    if args.keep is None:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
