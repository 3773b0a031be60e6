"""Access-control rules for a run, generated from its scenario.

Every process of a run is a zenoh user (``plant``, ``reference``, ``agent-<id>``; see
``formation.run.security.process_names``). ``permissions`` says, from the graph, which keys each may
publish and subscribe to; ``access_control`` turns that into the ``access_control`` section of the
router's zenoh config, deny by default. The router is the one enforcement point: every other
process is its client, so a message that the rules do not allow never leaves the router.

What the graph allows (keys as in ``bus.keys``):

    plant       puts measurement/<every robot>, clock, control; reads every command, the reference
                state, every info and control (where a control it did not send is a forgery)
    reference   puts reference/state; reads clock, control
    agent-<i>   puts robot/<i>/shared and robot/<i>/command; reads its own measurement, the shared
                keys of its graph neighbours, the reference state if pinned, control

Each process also declares its own liveliness tokens and watches the run's tokens (presence only,
no data), and puts its own info key.

Zenoh checks a flow at each side of the router: ``ingress`` (from the client into the router) for
what a client may publish and declare, ``egress`` (from the router to the client) for what it may
receive, and the subscriber declarations a publisher must see to route its samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from bus.keys import Keys


@dataclass(frozen=True, slots=True)
class Permissions:
    """What one process may do: key expressions it may put to and subscribe to; its tokens."""

    put: tuple[str, ...]
    sub: tuple[str, ...]
    tokens: tuple[str, ...]


def permissions(scenario: Any, keys: Keys) -> dict[str, Permissions]:
    """Process name -> what the scenario's graph lets it do."""
    ids = list(scenario.ids)
    has_ref = scenario.reference is not None
    out: dict[str, Permissions] = {}

    def tokens(role: str, ident: str) -> tuple[str, ...]:
        return (keys.alive(role, ident), keys.ready(role, ident), keys.sees(ident, "*"))

    out["plant"] = Permissions(
        put=(
            *(keys.measurement(r) for r in ids),
            *((keys.clock,) if has_ref else ()),
            keys.control,
            keys.info("plant", "plant"),
        ),
        sub=(
            *(keys.command(r) for r in ids),
            *((keys.reference_state,) if has_ref else ()),
            keys.info_all,
            keys.control,
        ),
        tokens=tokens("plant", "plant"),
    )
    if has_ref:
        out["reference"] = Permissions(
            put=(keys.reference_state, keys.info("reference", "reference")),
            sub=(keys.clock, keys.control),
            tokens=tokens("reference", "reference"),
        )
    for r in ids:
        out[f"agent-{r}"] = Permissions(
            put=(keys.shared(r), keys.command(r), keys.info("agent", r)),
            sub=(
                keys.measurement(r),
                *(keys.shared(j) for j in scenario.neighbours[r]),
                *((keys.reference_state,) if has_ref and scenario.is_pinned(r) else ()),
                keys.control,
            ),
            tokens=tokens("agent", r),
        )
    return out


def access_control(
    perms: dict[str, Permissions],
    keys: Keys,
    usernames: bool = True,
    cert_common_names: bool = False,
) -> dict[str, Any]:
    """The router's ``access_control`` config section: deny by default, allow what ``perms`` say.

    A process is known by its name: as its usrpwd user name, and/or (``cert_common_names``) as
    the common name of its TLS client certificate (mutual TLS). With both, both must match.
    """
    if not (usernames or cert_common_names):
        raise ValueError(
            "access control needs a way to name processes: usernames and/or certificate common "
            "names"
        )
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def rule(rid: str, flows: list[str], messages: list[str], key_exprs: tuple[str, ...]) -> str:
        rules.append(
            {
                "id": rid,
                "permission": "allow",
                "flows": flows,
                "messages": messages,
                "key_exprs": list(key_exprs),
            }
        )
        return rid

    for name, p in perms.items():
        ids = [
            rule(f"{name}/publish", ["ingress"], ["put"], p.put),
            # the plant subscribes to every info key with one wildcard: a publisher must see it
            rule(
                f"{name}/learn-subscribers",
                ["egress"],
                ["declare_subscriber"],
                (*p.put, keys.info_all),
            ),
            rule(f"{name}/subscribe", ["ingress"], ["declare_subscriber"], p.sub),
            rule(f"{name}/receive", ["egress"], ["put"], p.sub),
            rule(f"{name}/tokens", ["ingress"], ["liveliness_token"], p.tokens),
            rule(
                f"{name}/watch",
                ["ingress", "egress"],
                ["declare_liveliness_subscriber", "liveliness_query", "liveliness_token", "reply"],
                (keys.tokens_all,),
            ),
        ]
        subject: dict[str, Any] = {"id": name}
        if usernames:
            subject["usernames"] = [name]
        if cert_common_names:
            subject["cert_common_names"] = [name]
        subjects.append(subject)
        policies.append({"id": name, "rules": ids, "subjects": [name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
