"""How the processes of a run reach each other: the bus configuration of each process.

``bus_plan``: peers on this machine, each listening on its own port and connected to the
partners the graph gives it (plant <-> every agent and the reference; reference <-> the pinned
agents; agent <-> its neighbours). ``router_plan``: every process a client of one router, as
across containers or hosts (with credentials, access-control rules and TLS when asked).
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

from bus.config import BusConfig
from formation.run.security import ACL_FILE, CREDENTIALS_FILE, process_names, write_security
from scenarios.schema import Scenario


def free_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """n distinct free TCP ports on ``host`` (bound, read, released)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def link_plan(scenario: Scenario) -> dict[str, set[str]]:
    """Which processes need a direct zenoh link: process name -> partners."""
    links: dict[str, set[str]] = {n: set() for n in process_names(scenario)}

    def link(a: str, b: str) -> None:
        links[a].add(b)
        links[b].add(a)

    for r in scenario.ids:
        link("plant", f"agent-{r}")
    if scenario.reference is not None:
        link("plant", "reference")
        for r in scenario.graph.pinned:
            link("reference", f"agent-{r}")
    for u, v in scenario.graph.edges:
        link(f"agent-{u}", f"agent-{v}")
    return links


def router_plan(
    scenario: Scenario,
    host: str = "127.0.0.1",
    lease_ms: int | None = None,
    port: int | None = None,
    auth_dir: Path | None = None,
    run_id: str | None = None,
    tls_dir: Path | None = None,
) -> dict[str, BusConfig]:
    """Every process a client of one router at ``host`` (as across containers or hosts).

    With ``auth_dir``, the router accepts only the usrpwd credentials it lists in
    ``auth_dir/credentials`` (written there, mode 0600): one user and a random password per process,
    which reads its own from ``auth_dir/secrets/<name>`` (mode 0600, never on a command line);
    and it enforces the access-control rules of the graph (``auth_dir/acl.json``, see ``bus.acl``)
    on the keys of ``run_id`` (of any run if None).

    With ``tls_dir`` (certificates the user supplies: ``ca.pem``, and ``NAME.pem``/``NAME.key`` for
    the router and every process), the links are TLS with mutual authentication; the rules then
    also name each process by its certificate's common name (its process name).
    """
    port = port or free_ports(1, host)[0]
    names = process_names(scenario)
    creds = (
        write_security(scenario, auth_dir, run_id, tls=tls_dir is not None)
        if auth_dir is not None
        else {}
    )
    proto = "tls" if tls_dir is not None else "tcp"

    def tls(name: str) -> dict[str, Any]:  # BusConfig's tls_ca, tls_cert and tls_key
        if tls_dir is None:
            return {}
        return {
            "tls_ca": tls_dir / "ca.pem",
            "tls_cert": tls_dir / f"{name}.pem",
            "tls_key": tls_dir / f"{name}.key",
        }

    plan = {
        "router": BusConfig(
            mode="router",
            listen=(f"{proto}/{host}:{port}",),
            lease_ms=lease_ms,
            auth_file=auth_dir / CREDENTIALS_FILE if auth_dir is not None else None,
            acl_file=auth_dir / ACL_FILE if auth_dir is not None else None,
            **tls("router"),
        )
    }
    for n in names:
        plan[n] = BusConfig(
            mode="client",
            connect=(f"{proto}/{host}:{port}",),
            lease_ms=lease_ms,
            user=n if creds else None,
            password_file=creds.get(n),
            **tls(n),
        )
    return plan


def bus_plan(
    scenario: Scenario, host: str = "127.0.0.1", lease_ms: int | None = None
) -> dict[str, BusConfig]:
    """Per process: listen on its own port, connect to the partners listed before it."""
    links = link_plan(scenario)
    order = list(links)
    ports = dict(zip(order, free_ports(len(order), host)))
    plan = {}
    for i, name in enumerate(order):
        earlier = [p for p in order[:i] if p in links[name]]
        plan[name] = BusConfig(
            mode="peer",
            listen=(f"tcp/{host}:{ports[name]}",),
            connect=tuple(f"tcp/{host}:{ports[p]}" for p in earlier),
            gossip=False,
            lease_ms=lease_ms,
        )
    return plan
