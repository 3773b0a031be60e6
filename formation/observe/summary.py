"""A run's summary as data: what ``formation.observe.metrics.summarize`` finds, what the report
prints and what ``summary.json`` holds (``Summary.to_dict``; its keys are the ones readers of
the file have always had, thresholds included, e.g. ``"settling_s": {"pattern_m<0.02": ...}``).

Pure Python: a summary read back from ``summary.json`` (``Summary.from_dict``) needs no numpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final


@dataclass(frozen=True)
class Threshold:
    """An error signal's settling threshold: the error, the bound, the bound in words."""

    error: str
    below: float
    shown: str

    @property
    def key(self) -> str:
        """The key of its settling time in summary.json (``pattern_m<0.02``)."""
        return f"{self.error}<{self.below:g}"


# the consensus runs' error signals (docs/controllers.md §3.5), each with its threshold
ERRORS: Final = (
    Threshold("pattern_m", 0.02, "2 cm"),
    Threshold("centroid_m", 0.01, "1 cm"),
    Threshold("heading_rad", 0.01, "0.01 rad"),
    Threshold("turn_rate_radps", 0.01, "0.01 rad/s"),
)
FOLLOWER: Final = Threshold("settling_s", 0.02, "2 cm")  # a follower's ||p^d - p||
RECOVERY: Final = Threshold("recovery_s", 0.02, "2 cm")  # the same, after the first event
VELOCITY: Final = Threshold("settling_s", 0.01, "0.01")  # the torque laws' |u~|_inf


@dataclass(frozen=True)
class ErrorSummary:
    """A run with a reference and a pattern: its errors (by error name), their settling times,
    the decay of the pattern error and the graph's lambda_min(L + B)."""

    initial: dict[str, float]
    final: dict[str, float]
    max_last_quarter: dict[str, float]
    settling_s: dict[str, float]  # by error name: below its threshold of ERRORS from then on
    lambda_min_h: float
    decay_window_s: tuple[float, float]
    decay_rate: float
    alpha_lambda_min_h: float | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "initial": dict(self.initial),
            "final": dict(self.final),
            "max_last_quarter": dict(self.max_last_quarter),
            "settling_s": {th.key: self.settling_s[th.error] for th in ERRORS},
            "lambda_min_h": self.lambda_min_h,
            "decay_window_s": list(self.decay_window_s),
            "decay_rate": self.decay_rate,
        }
        if self.alpha_lambda_min_h is not None:
            out["alpha_lambda_min_h"] = self.alpha_lambda_min_h
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ErrorSummary | None:
        if "settling_s" not in d:
            return None
        settling = d["settling_s"]
        t0, t1 = d.get("decay_window_s", [math.nan, math.nan])
        return cls(
            initial=dict(d["initial"]),
            final=dict(d["final"]),
            max_last_quarter=dict(d.get("max_last_quarter", {})),
            settling_s={th.error: float(settling.get(th.key, math.nan)) for th in ERRORS},
            lambda_min_h=float(d.get("lambda_min_h", math.nan)),
            decay_window_s=(float(t0), float(t1)),
            decay_rate=float(d.get("decay_rate", math.nan)),
            alpha_lambda_min_h=d.get("alpha_lambda_min_h"),
        )


_OPTIONAL: Final = (
    "trace_note",
    "message_age_ticks",
    "aborted",
    "followers",
    "velocity_error",
    "disagreement",
    "pacing",
)


@dataclass(frozen=True)
class Summary:
    """What a run did: its size, peaks, and the sections that apply to it (None otherwise)."""

    scenario: str
    complete: bool
    ticks: int
    duration_s: float
    peak_abs_v_mps: float
    peak_abs_w_radps: float
    peak_abs_command: list[float]
    trace_note: str | None = None
    message_age_ticks: dict[str, dict[str, float]] | None = None  # free-running runs
    aborted: str | None = None  # why the run stopped early
    followers: dict[str, dict[str, Any]] | None = None  # leader-follower runs, per follower
    velocity_error: dict[str, float] | None = None  # torque laws
    disagreement: dict[str, float] | None = None  # consensus without a reference
    errors: ErrorSummary | None = None  # a reference and a pattern
    pacing: dict[str, Any] | None = None  # paced runs: the manifest's account of late ticks

    def to_dict(self) -> dict[str, Any]:
        """summary.json's content."""
        out: dict[str, Any] = {
            "scenario": self.scenario,
            "complete": self.complete,
            "ticks": self.ticks,
            "duration_s": self.duration_s,
            "peak_abs_v_mps": self.peak_abs_v_mps,
            "peak_abs_w_radps": self.peak_abs_w_radps,
            "peak_abs_command": list(self.peak_abs_command),
        }
        for name in _OPTIONAL:
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        if self.errors is not None:
            out.update(self.errors.to_dict())
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Summary:
        """A summary read back from summary.json."""
        return cls(
            scenario=str(d.get("scenario", "")),
            complete=bool(d.get("complete")),
            ticks=int(d.get("ticks", 0)),
            duration_s=float(d.get("duration_s", 0.0)),
            peak_abs_v_mps=float(d.get("peak_abs_v_mps", math.nan)),
            peak_abs_w_radps=float(d.get("peak_abs_w_radps", math.nan)),
            peak_abs_command=list(d.get("peak_abs_command", [])),
            **{name: d[name] for name in _OPTIONAL if name in d},
            errors=ErrorSummary.from_dict(d),
        )

    def sweep_metrics(self) -> dict[str, float]:
        """The flat numbers a sweep tabulates for one run."""
        out: dict[str, float] = {}
        if self.errors is not None:
            for section in ("final", "max_last_quarter"):
                for k, v in getattr(self.errors, section).items():
                    out[f"{k}_{section}"] = v
            for k, v in self.errors.settling_s.items():
                out[f"settling_{k}_s"] = v
            out["decay_rate"] = self.errors.decay_rate
        for k, v in (self.disagreement or {}).items():
            out[f"disagreement_{k}"] = v
        out["peak_abs_v_mps"] = self.peak_abs_v_mps
        out["peak_abs_w_radps"] = self.peak_abs_w_radps
        return out
