"""Helpers for the integration tests: waiting on conditions, a layout started by hand."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from plant import TRACE_FILE, Trace


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` until true; fail naming ``what`` after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@dataclass
class Layout:
    """A processes layout started by hand (the launcher's pieces), for fault tests."""

    run_dir: Path
    run_id: str
    procs: dict[str, subprocess.Popen[bytes]]
    plan: dict

    def wait(self, name: str, timeout_s: float = 60) -> int:
        return self.procs[name].wait(timeout=timeout_s)

    def stop_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()

    def ticks_written(self) -> int:
        f = self.run_dir / TRACE_FILE
        return f.stat().st_size if f.exists() else 0

    def log(self, name: str) -> str:
        return (self.run_dir / "logs" / f"{name}.log").read_text(errors="replace")

    def manifest(self) -> dict:
        return json.loads((self.run_dir / "manifest.json").read_text())


def with_poses_not_finite(run_dir: Path, where: dict[int, list[tuple[int, int]]]) -> None:
    """Rewrite a run's trace (checksums and all) with NaN, then +inf, -inf, ... in its tick
    records at ``where``: {tick index: [(robot column, state field), ...]} (what a model gone
    wrong writes; the plant itself aborts such a run)."""
    import msgpack

    from plant.trace.format import checksum

    path = run_dir / TRACE_FILE
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(path.read_bytes())
    records = [rec for rec in unpacker if isinstance(rec, dict)]  # (the checksums are ints)
    ticks = [rec for rec in records if rec.get("type") == "tick"]
    values = [float("nan"), float("inf"), float("-inf")]
    for i, cells in where.items():
        for n, (j, field) in enumerate(cells):
            ticks[i]["x"][j][field] = values[n % 3]
    framed = b""
    for rec in records:
        data = msgpack.packb(rec)
        framed += data + checksum(data)
    path.write_bytes(framed)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def same_trace(a: Trace, b: Trace) -> bool:
    """Two traces with the same states, commands, reference and telemetry, bit for bit."""
    return (
        a.state.tobytes() == b.state.tobytes()
        and a.command.tobytes() == b.command.tobytes()
        and a.reference is not None
        and b.reference is not None
        and a.reference.tobytes() == b.reference.tobytes()
        and all(a.telemetry[k].tobytes() == b.telemetry[k].tobytes() for k in a.telemetry)
    )


def make_certs(out: Path, names: list[str], ca_name: str = "formation-test-ca") -> Path:
    """A throw-away CA (``ca.pem``) and, for each name, ``NAME.pem``/``NAME.key`` signed by it
    (common name NAME; valid for 127.0.0.1 and localhost, as server and as client). openssl CLI."""
    out.mkdir(parents=True, exist_ok=True)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]

    def ssl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=out)

    ssl(
        "req",
        "-x509",
        *ec,
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        f"/CN={ca_name}",
    )
    (out / "leaf.ext").write_text(
        "subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
    )
    for n in names:
        ssl("req", "-new", *ec, "-keyout", f"{n}.key", "-out", f"{n}.csr", "-subj", f"/CN={n}")
        ssl(
            "x509",
            "-req",
            "-in",
            f"{n}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-days",
            "2",
            "-out",
            f"{n}.pem",
            "-extfile",
            "leaf.ext",
        )
    return out


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@contextlib.contextmanager
def network_hosts(n: int) -> Iterator[tuple[str, list[str]]]:
    """``n`` network namespaces on a bridge, as separate hosts: (subnet, names); host i (from 1)
    has address SUBNET.i. Skips where there is no root or no iproute2."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 (ip netns) to make test hosts")
    tag = f"fc{os.getpid() % 10000}"
    subnet = f"10.213.{os.getpid() % 250}"
    names = [f"{tag}-h{i}" for i in range(1, n + 1)]
    try:
        _ip("link", "add", f"br-{tag}", "type", "bridge")
        _ip("link", "set", f"br-{tag}", "up")
        for i, ns in enumerate(names, start=1):
            _ip("netns", "add", ns)
            _ip("link", "add", f"v{tag}{i}", "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("link", "set", f"v{tag}{i}", "master", f"br-{tag}", "up")
            _ip("netns", "exec", ns, "ip", "addr", "add", f"{subnet}.{i}/24", "dev", "eth0")
            _ip("netns", "exec", ns, "ip", "link", "set", "eth0", "up")
            _ip("netns", "exec", ns, "ip", "link", "set", "lo", "up")
    except subprocess.CalledProcessError as exc:
        for ns in names:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", f"br-{tag}"], capture_output=True)
        pytest.skip(
            f"cannot make network namespaces here: {exc.stderr.decode(errors='replace').strip()}"
        )
    try:
        yield subnet, names
    finally:
        for ns in names:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", f"br-{tag}"], capture_output=True)
