"""``formation compose SCENARIO``: the docker-compose file of a run across containers.

One image (the Dockerfile at the root of the repository), built once by the router's service
and used by every other; services differ only in their command: a zenoh router, the plant, the
reference and one agent per robot, all clients of the router. The router answers a health
check once it listens, and every other service starts after that; the run's own start barrier
(liveliness tokens) does the rest. ``docker compose up --exit-code-from plant`` returns when the
run is over with the plant's exit status: the agents and the reference wait for the plant to go
before they exit, the plant writes its summary and figures before it goes, and a controller the
fault plan restarts is restarted inside its container (``formation agent --restart-planned``).
Run directories go to the ``./runs`` volume. The scenario file is the one source of truth:
nothing of it is copied into the compose file but its name and the ``--set`` overrides; a
scenario file of the user's and the FMUs it names are mounted read-only (``_mounts``).

With ``remote`` robots, their agents go to a second file for another host
(``<name>.remote.yml``): they connect to the router at ``$FORMATION_ROUTER`` (its host's
address), which the first file publishes on port ``$FORMATION_ROUTER_PORT`` (7447).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from scenarios.schema import Scenario

ROUTER_PORT = 7447
IMAGE = "formation-cosim:local"
# the image is built with the host's network: apt-get and pip reach their registries on any engine
BUILD: dict[str, Any] = {"context": ".", "network": "host"}
HEALTHCHECK = [
    "CMD",
    "python3",
    "-c",
    f"import socket; socket.create_connection(('127.0.0.1', {ROUTER_PORT}), 1)",
]


class _Dumper(yaml.SafeDumper):
    """Plain YAML: every value written out where it is used (no anchors), lists of words on
    one line, long strings never folded."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _flow_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flow = all(isinstance(x, str) for x in data) and len(data) > 1
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _flow_list)


def dump(comments: Sequence[str], data: Mapping[str, Any]) -> str:
    """A compose file: its comment lines, then ``data`` as YAML (quoted wherever YAML needs it:
    a host path holding ": " or " #" stays one string)."""
    body = yaml.dump(dict(data), Dumper=_Dumper, sort_keys=False, width=10_000)
    return "".join(f"# {c}\n" for c in comments) + body


def _cmd(args: Sequence[str]) -> list[str]:
    return ["formation", *args]


def _scenario_ref(scenario: Scenario, scenario_arg: str | None) -> str:
    ref = str(scenario_arg) if scenario_arg is not None else scenario.name
    if Path(ref).suffix == ".toml" and Path(ref).parent.name == "scenarios":
        ref = Path(ref).stem  # a shipped scenario: by name, as the image has it
    return ref


def _mounts(scenario: Scenario, ref: str) -> tuple[str, list[str], list[str]]:
    """What the containers see of the host: the scenario as they name it, the volumes
    (read-only) and the overrides that point robots at their FMUs inside.

    A scenario file of the user's is seen with its directory at /scenario (so FMUs beside or
    under it keep their relative paths); an FMU elsewhere at /fmus/<robot>/<its name>.
    """
    volumes, sets = [], []
    folder: Path | None = None
    if Path(ref).suffix in (".toml", ".json") and Path(scenario.source).is_file():
        folder = Path(scenario.source).resolve().parent
        volumes.append(f"{folder}:/scenario:ro")
        ref = f"/scenario/{Path(scenario.source).name}"
    for r in scenario.robots:
        if r.backend != "fmu" or r.fmu.startswith("builtin:"):
            continue
        fmu = Path(r.fmu).resolve()
        if folder is not None and fmu.is_relative_to(folder):
            continue
        inside = f"/fmus/{r.id}/{fmu.name}"
        volumes.append(f"{fmu}:{inside}:ro")
        sets.append(f"robots.{r.id}.fmu={json.dumps(inside)}")
    return ref, volumes, sets


def compose_files(
    scenario: Scenario,
    scenario_arg: str | None,
    overrides: Sequence[str] = (),
    remote: Sequence[str] = (),
    remote_file: str = "docker-compose.remote.yml",
) -> tuple[str, str | None]:
    """The compose file of the run, and the one of its ``remote`` robots (None without any),
    which is to be called ``remote_file``."""
    ref, volumes, inside = _mounts(scenario, _scenario_ref(scenario, scenario_arg))
    sets = [x for o in [*overrides, *inside] for x in ("--set", o)]
    run_id = f"compose-{scenario.name}"
    remote = [r for r in scenario.ids if r in set(remote)]
    local = [r for r in scenario.ids if r not in remote]
    shown = _scenario_ref(scenario, scenario_arg)
    generated = f"formation compose {shown}{''.join(f' --set {o}' for o in overrides)}"
    if remote:
        generated += f" --remote {','.join(remote)}"
    header = f"Generated by `{generated}`: do not edit, regenerate."
    name = f"formation-{scenario.name.replace('_', '-')}"
    common = [ref, *sets, "--run-id", run_id, "--mode", "client"]
    here = [*common, "--connect", f"tcp/router:{ROUTER_PORT}"]
    mounted = ["./runs:/runs", *volumes]
    service = {  # what every service but the router has (the router's service builds the image)
        "image": IMAGE,
        "pull_policy": "never",
        "volumes": mounted,
        "depends_on": {"router": {"condition": "service_healthy"}},
    }
    services: dict[str, Any] = {"router": _router(published=bool(remote), run_id=run_id)}
    # (each `up` replaces the run of the last one in ./runs/<scenario>)
    plant = ["plant", *here, "--out", f"/runs/{scenario.name}", "--force"]
    services["plant"] = {**service, "command": _cmd(plant)}
    if scenario.reference is not None:
        services["reference"] = {**service, "command": _cmd(["reference", *here])}
    services.update(_agents(scenario, local, here, service, restart_on_failure=False))
    comments = [
        header,
        f"docker compose up --build --exit-code-from plant   (the run: ./runs/{scenario.name})",
    ]
    main = dump(comments, {"name": name, "services": services})
    if not remote:
        return main, None
    there = [
        *common,
        "--connect",
        "tcp/${FORMATION_ROUTER:?the router's host}:${FORMATION_ROUTER_PORT:-7447}",
    ]
    away = {"image": IMAGE, "pull_policy": "never", "volumes": mounted}
    agents = _agents(scenario, remote, there, away, restart_on_failure=True, builds=True)
    second = dump(
        [header, f"FORMATION_ROUTER=ROUTER_HOST docker compose -f {remote_file} up --build"],
        {"name": f"{name}-remote", "services": agents},
    )
    return main, second


def remote_path(main: Path) -> Path:
    """Where the remote robots' file goes: beside the main one (``docker-compose.remote.yml``)."""
    return main.with_name(main.stem + ".remote" + (main.suffix or ".yml"))


def _router(published: bool, run_id: str) -> dict[str, Any]:
    # it ends with the run, as every other service does: `docker compose up` returns whether or
    # not compose saw each container's exit
    command = ["router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}", "--until-run", run_id]
    router: dict[str, Any] = {
        "image": IMAGE,
        "build": dict(BUILD),
        "command": _cmd(command),
        "healthcheck": {"test": HEALTHCHECK, "interval": "1s", "timeout": "2s", "retries": 60},
    }
    if published:  # agents on another host reach it through the host's port
        router["ports"] = [f"${{FORMATION_ROUTER_PORT:-{ROUTER_PORT}}}:{ROUTER_PORT}"]
    return router


def _agents(
    scenario: Scenario,
    robots: Sequence[str],
    bus: list[str],
    service: Mapping[str, Any],
    restart_on_failure: bool,
    builds: bool = False,
) -> dict[str, Any]:
    """The agents' services (the first one building the image, with ``builds``)."""
    killed = {o.robot for o in scenario.outages()}
    out: dict[str, Any] = {}
    for i, r in enumerate(robots):
        # a planned kill happens inside the container, which outlives it
        planned = ["--restart-planned"] if r in killed else []
        agent = {**service, **({"build": dict(BUILD)} if builds and i == 0 else {})}
        agent["command"] = _cmd(["agent", *bus, "--robot", r, *planned])
        if restart_on_failure:  # (started before the router is up: until it is)
            agent["restart"] = "on-failure"
        out[f"agent-{r.lower()}"] = agent
    return out
