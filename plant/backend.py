"""The robot backend contract, the factory that makes a run's backends, and the fleet that steps
them together.

A backend is one robot's dynamics: native (``plant.native``: the kinematic unicycle, the single
integrator, the dynamic robot of chapters 4-5) or an FMU instance (``plant.fmu``). A run's FMU
robots share one host (by default a child process of the plant): the fleet steps every robot,
then has each host make its robots' tick in one exchange.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

from plant.native import DynamicRobot, KinematicRobot, SingleIntegrator
from primitives.errors import ScenarioError
from scenarios.schema import RobotSpec, Scenario

if TYPE_CHECKING:
    from plant.fmu.host import Host
    from plant.fmu.mapping import ResolvedMap


class RobotBackend(Protocol):
    """One robot's dynamics, stepped by the plant.

    Implementers provide ``measure`` (x, y, theta, v, w of the front point) and ``step``,
    which integrates over [t0, t0 + h] with ``u`` (the command's two numbers) held; ``close``
    releases resources.
    """

    robot_id: str

    def measure(self) -> tuple[float, ...]: ...

    def step(self, u: tuple[float, ...], t0: float, h: float) -> None: ...

    def displace(self, dx: float, dy: float, dtheta: float) -> None: ...

    def close(self) -> None: ...


def make_backend(spec: RobotSpec, substeps: int) -> RobotBackend:
    """The native backend a robot spec asks for (FMU robots: ``make_backends``)."""
    if spec.backend == "native" and spec.model == "kinematic":
        return KinematicRobot(spec, substeps)
    if spec.backend == "native" and spec.model == "single_integrator":
        return SingleIntegrator(spec, substeps)
    if spec.backend == "native" and spec.model == "dynamic":
        return DynamicRobot(spec, substeps)
    if spec.backend == "fmu":
        from plant.fmu import FmuRobot  # (fmpy is imported by FMU runs only)

        return FmuRobot(spec, substeps)
    raise ValueError(f"robot {spec.id}: no backend for model {spec.model!r} on {spec.backend!r}")


def resolve_fmus(scenario: Scenario) -> dict[str, ResolvedMap]:
    """Every FMU robot's mapping resolved against its FMU, or a ScenarioError with every problem
    of every robot at once."""
    robots = [r for r in scenario.robots if r.backend == "fmu"]
    if not robots:
        return {}
    from plant.fmu.mapping import resolve

    resolved, problems = {}, []
    for r in robots:
        m, found = resolve(r, scenario.time.substeps)
        problems += found
        if m is not None:
            resolved[r.id] = m
    if problems:
        raise ScenarioError(problems, scenario.source)
    return resolved


def make_backends(
    scenario: Scenario, resolved: Mapping[str, ResolvedMap] | None = None
) -> dict[str, RobotBackend]:
    """Every robot's backend, its FMU robots in one host (``resolved``: their mappings, resolved
    once for the run; resolved here if not given)."""
    fmus = resolve_fmus(scenario) if resolved is None else resolved
    backends: dict[str, RobotBackend] = {}
    host: Any = None
    try:
        for r in scenario.robots:
            if r.backend != "fmu":
                backends[r.id] = make_backend(r, scenario.time.substeps)
                continue
            from plant.fmu import FmuRobot, make_host

            if host is None:
                host = make_host(len(fmus), scenario.run.tick_timeout_s)
            timeouts = (scenario.run.start_timeout_s, scenario.run.tick_timeout_s)
            backends[r.id] = FmuRobot(r, scenario.time.substeps, fmus[r.id], host, timeouts)
    except BaseException:
        for b in backends.values():
            b.close()
        if host is not None:
            host.shutdown()
        raise
    return backends


class Fleet:
    """Every robot of a run, stepped together: the native ones in turn, the FMU robots of each
    host in one exchange with it."""

    def __init__(self, backends: Mapping[str, RobotBackend], ids: Sequence[str]) -> None:
        self.robots = [backends[r] for r in ids]
        hosts: list[Host] = []
        for b in self.robots:
            host = getattr(b, "host", None)
            if host is not None and all(host is not h for h in hosts):
                hosts.append(host)
        self.hosts = hosts

    def measure(self) -> list[tuple[float, ...]]:
        return [b.measure() for b in self.robots]

    def start(self, us: Sequence[tuple[float, ...]], t: float, h: float) -> None:
        """Begin the tick: the native robots step, the FMU hosts start theirs (``finish``
        collects them; in between the plant writes the tick)."""
        for b, u in zip(self.robots, us):
            b.step(u, t, h)
        for host in self.hosts:
            host.start(t, h)

    def finish(self, t: float, h: float) -> None:
        for host in self.hosts:
            host.flush(t, h)

    def step(self, us: Sequence[tuple[float, ...]], t: float, h: float) -> None:
        self.start(us, t, h)
        self.finish(t, h)

    def cancel(self) -> None:
        """Give up what any FMU host is doing (a stop signal while an FMU hangs)."""
        for host in self.hosts:
            host.cancel()

    def close(self) -> None:
        for b in self.robots:
            b.close()
        for host in self.hosts:
            host.shutdown()
