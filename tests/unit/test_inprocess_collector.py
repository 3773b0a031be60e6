"""A run in one process and Python's cycle collector: frozen and sized for the ticks, and left
as it was found afterwards (a notebook runs one scenario after another in one interpreter)."""

from __future__ import annotations

import gc
import json
from pathlib import Path

from formation.experiments.generate import ring_scenario
from formation.run.inprocess import run_inprocess
from scenarios import load_scenario


def _ring(tmp_path: Path, n: int) -> Path:
    path = tmp_path / "ring.json"
    path.write_text(json.dumps(ring_scenario(n, duration_s=0.2, chords=False, pinned=[0])))
    return path


def test_the_ticks_run_with_start_up_frozen_and_the_collector_as_it_was_afterwards(
    tmp_path: Path,
) -> None:
    seen: list[tuple[tuple[int, int, int], int]] = []
    before = gc.get_threshold()
    result = run_inprocess(
        load_scenario(_ring(tmp_path, 200)),
        tmp_path / "run",
        progress=lambda k, last, rate: seen.append((gc.get_threshold(), gc.get_freeze_count())),
    )
    assert result.status == "ok", result.error
    assert seen, "the run reported no progress"
    for threshold, frozen in seen:
        assert threshold[0] == max(before[0], 8 * 200) and threshold[1:] == before[1:]
        assert frozen > 0
    assert gc.get_threshold() == before
    assert gc.get_freeze_count() == 0


def test_a_process_that_froze_objects_of_its_own_keeps_them_frozen(tmp_path: Path) -> None:
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        result = run_inprocess(load_scenario(_ring(tmp_path, 6)), tmp_path / "run")
        assert result.status == "ok", result.error
        # (still frozen, and nothing of the run's added; a frozen object may have been freed)
        assert 0.9 * frozen < gc.get_freeze_count() <= frozen
    finally:
        gc.unfreeze()
