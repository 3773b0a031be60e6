"""The one place that builds key expressions.

Every key of a run lives under its prefix (default ``formation/<run>``), so two runs on one
network never see each other (docs/semantics.md §10)::

    <prefix>/robot/<id>/measurement    plant -> agent <id>
    <prefix>/robot/<id>/shared         agent <id> -> its graph neighbours
    <prefix>/robot/<id>/command        agent <id> -> plant
    <prefix>/reference/state           reference -> pinned agents (and the plant, for the trace)
    <prefix>/clock                     plant -> reference
    <prefix>/control                   plant -> everyone: end or abort
    <prefix>/info/<role>/<id>          every process -> plant: what it is, its counters
    <prefix>/alive/<role>/<id>         liveliness token: subscriptions declared
    <prefix>/ready/<role>/<id>         liveliness token: everyone it publishes to is alive
    <prefix>/sees/<id>/<robot>         liveliness token: process <id> (a robot id or ``reference``)
                                       knows that robot's subscriptions (its latest process's)
"""

from __future__ import annotations

from dataclasses import dataclass

ROLES = ("plant", "agent", "reference")


def valid_segment(s: str) -> bool:
    """True for a non-empty key segment without zenoh's special characters."""
    return bool(s) and not any(ch in s for ch in "/*$?#@ ")


@dataclass(frozen=True, slots=True)
class Keys:
    """Key builder for one run."""

    prefix: str

    def measurement(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/measurement"

    def shared(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/shared"

    def command(self, robot: str) -> str:
        return f"{self.prefix}/robot/{robot}/command"

    @property
    def reference_state(self) -> str:
        return f"{self.prefix}/reference/state"

    @property
    def clock(self) -> str:
        return f"{self.prefix}/clock"

    @property
    def control(self) -> str:
        return f"{self.prefix}/control"

    def info(self, role: str, ident: str) -> str:
        return f"{self.prefix}/info/{role}/{ident}"

    @property
    def info_all(self) -> str:
        return f"{self.prefix}/info/**"

    def alive(self, role: str, ident: str) -> str:
        return f"{self.prefix}/alive/{role}/{ident}"

    def ready(self, role: str, ident: str) -> str:
        return f"{self.prefix}/ready/{role}/{ident}"

    def sees(self, observer: str, robot: str) -> str:
        return f"{self.prefix}/sees/{observer}/{robot}"

    @property
    def tokens_all(self) -> str:
        return f"{self.prefix}/*/*/*"

    def parse_token(self, key: str) -> tuple[str, str, str] | None:
        """``<prefix>/<alive|ready>/<role>/<id>`` -> (kind, role, id), else None."""
        if not key.startswith(self.prefix + "/"):
            return None
        parts = key[len(self.prefix) + 1 :].split("/")
        if len(parts) != 3 or parts[0] not in ("alive", "ready") or parts[1] not in ROLES:
            return None
        return parts[0], parts[1], parts[2]

    def parse_sees(self, key: str) -> tuple[str, str] | None:
        """``<prefix>/sees/<observer>/<robot>`` -> (observer, robot), else None."""
        if not key.startswith(self.prefix + "/sees/"):
            return None
        parts = key[len(self.prefix) + 6 :].split("/")
        if len(parts) != 2 or not all(valid_segment(p) for p in parts):
            return None
        return parts[0], parts[1]

    def parse_info(self, key: str) -> tuple[str, str] | None:
        if not key.startswith(self.prefix + "/info/"):
            return None
        parts = key[len(self.prefix) + 6 :].split("/")
        if len(parts) != 2 or parts[0] not in ROLES:
            return None
        return parts[0], parts[1]


def run_prefix(run_id: str, root: str = "formation") -> str:
    """The key prefix of a run."""
    return f"{root}/{run_id}"
