"""Mappings of the unit robots (tests/fixtures/unitbot) that the FMU tests share."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

ROBOTS = ("r1", "r2", "r3", "r4", "r5", "r6")
WHEELS_MAP: dict[str, Any] = {
    "inputs": {"omega_R": "wheelRight", "omega_L": "wheelLeft"},
    "outputs": {"x": "posX", "y": "posY", "theta": "heading"},
    "initial": {"x": "x0", "y": "y0", "theta": "heading0"},
    "parameters": {"wheel_radius_m": "wheelRadius", "half_axle_m": "halfTrack"},
    "pose": "axle",
    "substeps": "nSteps",
}
WHEELS_UNITS = {
    "wheelRight": "rpm",
    "wheelLeft": "rev/min",
    "posX": "cm",
    "posY": "cm",
    "heading": "deg",
    "x0": "cm",
    "y0": "cm",
    "heading0": "deg",
    "wheelRadius": "cm",
    "halfTrack": "mm",
}
VW_MAP: dict[str, Any] = {
    "inputs": {"v": "v", "w": "w"},
    "outputs": {"x": "posX", "y": "posY", "theta": "heading"},
    "initial": {"x": "x0", "y": "y0", "theta": "heading0"},
    "parameters": {"d_m": "frontOffset"},
    "substeps": "nSteps",
}


def inline(value: Any) -> str:
    """A value as an inline TOML table (for --set)."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {inline(v)}" for k, v in value.items()) + "}"
    return json.dumps(value)


def fmu_robots(
    fmu: Path, fmu_map: dict[str, Any], robots: tuple[str, ...] = ROBOTS, **params: float
) -> list[str]:
    sets = []
    for r in robots:
        sets += [f'robots.{r}.backend="fmu"', f'robots.{r}.fmu="{fmu}"']
        sets.append(f"robots.{r}.fmu_map={inline(fmu_map)}")
        sets += [f"robots.{r}.{k}={v}" for k, v in params.items()]
    return sets


WHEELS = {"wheel_radius_m": 0.08, "half_axle_m": 0.2}


def ticks(run_dir: Path) -> bytes:
    """A trace's bytes after its header record and that record's checksum (the header holds
    the scenario, mapping included): every tick, event and the end, byte for byte."""
    import io

    import msgpack

    data = (run_dir / "trace.msgpack").read_bytes()
    unpacker = msgpack.Unpacker(io.BytesIO(data), raw=False)
    unpacker.unpack()  # the header
    unpacker.unpack()  # its CRC-32
    return data[unpacker.tell() :]
