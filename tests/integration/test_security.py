"""Authentication at the router (zenoh usrpwd): a run with per-process credentials is unaffected;
a session without them, or with a wrong password, cannot join."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import zenoh
from harness import free_port, make_certs, same_trace, wait_until

from bus import BusConfig, Command, Keys, Measurement, Shared, encode, run_prefix
from bus.zenoh_transport import ZenohTransport, zenoh_config
from formation import run_inprocess, run_processes
from formation.run.processes import Wiring
from plant import Trace
from scenarios import load_scenario

pytestmark = pytest.mark.integration


def test_an_authenticated_run_is_unaffected(tmp_path: Path) -> None:
    s = load_scenario("ch3_consensus", ["time.duration_s=1"])
    r = run_processes(s, tmp_path / "a", quiet=True, wiring=Wiring(router=True, auth=True))
    assert r.ok, r.error
    assert (
        tmp_path / "a" / "credentials"
    ).stat().st_mode & 0o077 == 0  # readable by the owner only
    assert (tmp_path / "a" / "trace.msgpack").read_bytes() == (
        run_inprocess(s, tmp_path / "i").run_dir / "trace.msgpack"
    ).read_bytes()


def try_open(endpoint: str, user: str | None, password: str | None) -> bool:
    return try_open_config(
        BusConfig(mode="client", connect=(endpoint,), user=user, password=password)
    )


def try_open_config(bc: BusConfig) -> bool:
    """True if a client session with ``bc`` opens (within 2 s)."""
    conf = zenoh_config(bc)
    conf.insert_json5("connect/timeout_ms", "2000")
    try:
        s = zenoh.open(conf)
    except zenoh.ZError:
        return False
    s.close()
    return True


def test_a_session_without_the_credentials_cannot_join(tmp_path: Path) -> None:
    creds = tmp_path / "credentials"
    creds.write_text("agent-r1:s3cret\n")
    port = free_port()
    router = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "formation",
            "router",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--auth-file",
            str(creds),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ep = f"tcp/127.0.0.1:{port}"
        end = time.monotonic() + 20
        ok = False
        while time.monotonic() < end and not ok:
            ok = try_open(ep, "agent-r1", "s3cret")  # the router may still be starting
        assert ok, "the right credentials should connect"
        assert not try_open(ep, None, None)
        assert not try_open(ep, "agent-r1", "guess")
        assert not try_open(ep, "rogue", "s3cret")
    finally:
        router.terminate()
        router.communicate(timeout=10)


def credentials(run_dir: Path) -> dict[str, str]:
    return dict(line.split(":", 1) for line in (run_dir / "credentials").read_text().splitlines())


def test_access_control_stops_a_compromised_agent_at_the_graph(
    start_layout, tmp_path: Path
) -> None:  # type: ignore[no-untyped-def]
    """A rogue holding agent r1's credentials (a compromised robot) reads what r1's graph
    neighbours share, and nothing else; its forged commands and shared states as r2 never reach
    anyone; the run's trace is the clean one."""
    s = load_scenario("ch3_consensus", ["time.duration_s=10"])
    lay = start_layout(s, auth=True)
    keys = Keys(run_prefix(lay.run_id))
    assert "r2" in s.neighbours["r1"] and "r3" not in s.neighbours["r1"]
    pw = credentials(lay.run_dir)["agent-r1"]
    rogue = ZenohTransport(
        BusConfig(mode="client", connect=lay.plan["plant"].connect, user="agent-r1", password=pw)
    )
    got: Counter[str] = Counter()
    try:
        for key in (
            keys.shared("r2"),
            keys.shared("r3"),
            keys.measurement("r2"),
            keys.reference_state,
            keys.measurement("r1"),
        ):
            rogue.subscribe(key, lambda k, data: got.update([k]))
        wait_until(lambda: got[keys.shared("r2")] > 0, 60, "the run to start")
        forge = rogue.publisher(keys.command("r2"))
        spoof = rogue.publisher(keys.measurement("r3"))
        share = rogue.publisher(keys.shared("r2"))
        time.sleep(0.3)
        for k in range(40):
            forge.put(encode(Command("r2", k, (9.0, 9.0)), lay.run_id, "r2"))
            spoof.put(encode(Measurement("r3", k, (0.0, 0.0, 0.0)), lay.run_id, "plant"))
            fake = Shared("r2", k, (9.0, 9.0, 0.0, 0.0, 0.0), {})
            share.put(encode(fake, lay.run_id, "r2"))
            time.sleep(0.01)
        assert lay.wait("plant", timeout_s=120) == 0, lay.log("plant")
    finally:
        rogue.close()
    for name, p in lay.procs.items():
        if name != "router":
            assert p.wait(timeout=20) == 0, (name, lay.log(name))
    lay.procs["router"].terminate()  # it serves until told to stop
    assert lay.wait("router", timeout_s=20) == 0
    # r1's graph allows r2's shared state (and r1's own keys); the rest never left the router
    assert got[keys.shared("r2")] > 0, got
    assert got[keys.shared("r3")] == got[keys.measurement("r2")] == 0, got
    m = lay.manifest()
    ticks = len(Trace.load(lay.run_dir).t)
    assert (
        m["participants"]["plant"]["received"][keys.command("r2")] == ticks
    )  # r2's own, none forged
    assert m["rejected_messages"] == {} or sum(m["rejected_messages"].values()) == 0, m[
        "rejected_messages"
    ]
    assert sum(m["participants"]["agent/r3"]["rejected"].values()) == 0
    assert same_trace(
        Trace.load(lay.run_dir), Trace.load(run_inprocess(s, tmp_path / "clean").run_dir)
    )


def test_the_generated_rules_cover_exactly_what_each_process_declares(tmp_path: Path) -> None:
    """Every subscription and publication a process of a good run declared (as its manifest
    records them) is allowed to it, and the rules allow no agent a non-neighbour's keys."""
    from bus.acl import permissions

    s = load_scenario("ch3_consensus", ["time.duration_s=0.5"])
    r = run_processes(s, tmp_path / "a", quiet=True, wiring=Wiring(router=True, auth=True))
    assert r.ok, r.error
    keys = Keys(run_prefix(r.manifest["run_id"]))
    perms = permissions(s, keys)
    assert set(r.manifest["participants"]) == {
        "plant",
        "reference/reference",
        *(f"agent/{i}" for i in s.ids),
    }
    for part, info in r.manifest["participants"].items():
        role, _, ident = part.partition("/")
        p = perms[
            "plant" if role == "plant" else "reference" if role == "reference" else f"agent-{ident}"
        ]
        subs = [k for k in info["subscriptions"] if not k.startswith("liveliness:")]
        assert set(subs) <= set(p.sub), (part, set(subs) - set(p.sub))
        assert set(info["publications"]) <= set(p.put), (
            part,
            set(info["publications"]) - set(p.put),
        )
    for r_id, nbs in s.neighbours.items():
        shared = {k for k in perms[f"agent-{r_id}"].sub if k.endswith("/shared")}
        assert shared == {keys.shared(j) for j in nbs}


def test_a_mutual_tls_run_is_unaffected_and_shuts_out_foreign_certificates(tmp_path: Path) -> None:
    """`formation run --auth --tls DIR` with the user's certificates: the trace is the clean one;
    a session with a certificate from another CA, or none, cannot join the router."""
    from formation.run.security import process_names

    s = load_scenario("ch3_consensus", ["time.duration_s=1"])
    certs = make_certs(tmp_path / "certs", ["router", *process_names(s)])
    foreign = make_certs(tmp_path / "foreign", ["agent-r1"], ca_name="someone-else")
    port = free_port()
    r = run_processes(
        s, tmp_path / "a", quiet=True, wiring=Wiring(auth=True, tls_dir=certs, router_port=port)
    )
    assert r.ok, r.error
    assert same_trace(
        Trace.load(tmp_path / "a"), Trace.load(run_inprocess(s, tmp_path / "i").run_dir)
    )
    acl = json.loads((tmp_path / "a" / "acl.json").read_text())
    assert {"usernames": ["agent-r1"], "cert_common_names": ["agent-r1"]}.items() <= next(
        x for x in acl["subjects"] if x["id"] == "agent-r1"
    ).items()

    router = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "formation",
            "router",
            "--listen",
            f"tls/127.0.0.1:{port}",
            "--tls-ca",
            str(certs / "ca.pem"),
            "--tls-cert",
            str(certs / "router.pem"),
            "--tls-key",
            str(certs / "router.key"),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    ep = f"tls/127.0.0.1:{port}"

    def joins(cert_dir: Path | None) -> bool:
        bc = BusConfig(
            mode="client",
            connect=(ep,),
            tls_ca=certs / "ca.pem",
            tls_cert=cert_dir / "agent-r1.pem" if cert_dir else None,
            tls_key=cert_dir / "agent-r1.key" if cert_dir else None,
        )
        return try_open_config(bc)

    try:
        end = time.monotonic() + 20
        ok = False
        while time.monotonic() < end and not ok:
            ok = joins(certs)  # the router may still be starting
        assert ok, "a certificate from the run's CA should connect"
        assert not joins(foreign)
        assert not joins(None)
    finally:
        router.terminate()
        router.communicate(timeout=10)


def test_a_restarted_pinned_controller_rejoins_through_the_router_rules(tmp_path: Path) -> None:
    """With access control on, the restarted r1 (pinned) is announced by its neighbours and the
    reference (their `sees` tokens are theirs to declare) and the run goes on, bit for bit."""
    ev = "events=[{kind='kill_agent', at_s=1.0, until_s=1.5, robot='r1'}]"
    s = load_scenario("ch3_consensus", [ev, "time.duration_s=2"])
    r = run_processes(s, tmp_path / "a", quiet=True, wiring=Wiring(auth=True))
    assert r.ok, r.error
    assert [(x["robot"], x["tick"]) for x in r.manifest["rejoins"]] == [("r1", 150)]
    assert (tmp_path / "a" / "trace.msgpack").read_bytes() == (
        run_inprocess(s, tmp_path / "i").run_dir / "trace.msgpack"
    ).read_bytes()


def _peer_rogue(lay) -> ZenohTransport:  # type: ignore[no-untyped-def]
    """A foreign session on the run's network: a peer connected to the plant and to every
    agent, no credentials."""
    ends = [e for name, bc in lay.plan.items() if name != "reference" for e in bc.listen]
    return ZenohTransport(BusConfig(mode="peer", connect=tuple(ends)))


@pytest.mark.parametrize("forgery", ["racing commands", "an abort", "racing shared states"])
def test_a_forger_in_the_peer_layout_is_named_as_such(start_layout, forgery: str) -> None:  # type: ignore[no-untyped-def]
    """In the peer layout a foreign session can publish as the run's processes. A second sender
    of one robot's commands or shared states (here answering r2's measurements as fast as it
    can, as if it were r2: its shared states moved robots 0.58 m off the clean run, the run "ok",
    before), or an abort the plant did not send, stops the run with that diagnosis and the way
    out (a router with credentials), not blame on innocent robots; every process's counters are
    in the manifest of the aborted run."""
    from bus import Control, Shared, decode

    s = load_scenario("ch3_consensus", ["time.duration_s=60"])
    lay = start_layout(s)
    keys = Keys(run_prefix(lay.run_id))
    rogue = _peer_rogue(lay)
    started: list[int] = []
    try:
        forge = rogue.publisher(keys.command("r2"))
        share = rogue.publisher(keys.shared("r2"))
        control = rogue.publisher(keys.control)

        def answer(key: str, data: bytes) -> None:
            k = decode(data, Measurement.KIND, lay.run_id, "plant").tick  # type: ignore[union-attr]
            started.append(k)
            if forgery == "racing commands":
                forge.put(encode(Command("r2", k, (0.1, 0.0)), lay.run_id, "r2"))
            elif forgery == "racing shared states":
                fake = Shared("r2", k, (9.0, 9.0, 0.0, 0.0, 0.0), {})
                share.put(encode(fake, lay.run_id, "r2"))

        rogue.subscribe(keys.measurement("r2"), answer)
        if forgery == "an abort":
            wait_until(lambda: len(started) > 50, 60, "the run to start")
            control.put(encode(Control(started[-1], "abort", "bye"), lay.run_id, "plant"))
        assert lay.wait("plant", timeout_s=60) != 0, lay.log("plant")
    finally:
        rogue.close()
    m = lay.manifest()
    assert m["status"] == "aborted", m["error"]
    if forgery == "racing commands":
        assert "robot r2's commands come from two senders" in m["error"], m["error"]
    elif forgery == "racing shared states":
        assert "saw it: robot r2's shared states come from two senders" in m["error"], m["error"]
    else:
        assert "a control message 'abort' for tick" in m["error"], m["error"]
        assert "came from a session that is not this plant" in m["error"], m["error"]
    assert "formation run --auth" in m["error"] and "went away" not in m["error"], m["error"]
    assert "late" not in m["error"], m["error"]
    for who in [f"agent/{r}" for r in s.ids] + ["reference/reference"]:
        assert m["participants"][who].get("final"), (who, m["participants"].get(who))
    if forgery != "racing shared states":
        assert m["participants"]["plant"]["rejected"].get("forged") == 1
    else:  # (a neighbour of r2's saw it first: it told the plant)
        seen = [m["participants"][f"agent/{r}"]["rejected"].get("forged", 0) for r in s.ids]
        assert sum(seen) >= 1, seen


def _children(pid: int) -> list[int]:
    """Every process descended from ``pid`` (as ps sees them)."""
    out = subprocess.run(["ps", "-e", "-o", "pid=,ppid="], capture_output=True, text=True)
    parent = {}
    for line in out.stdout.split("\n"):
        if line.strip():
            p, pp = map(int, line.split())
            parent[p] = pp
    found, frontier = [], [pid]
    while frontier:
        here = frontier.pop()
        kids = [p for p, pp in parent.items() if pp == here]
        found += kids
        frontier += kids
    return found


def test_no_password_is_on_a_command_line_or_in_the_manifest(tmp_path: Path) -> None:
    """`formation run --auth`: while it runs, no process's command line (what `ps` and
    /proc/PID/cmdline show any user) holds a password, nor does the manifest after; each
    password is in a file only its owner reads; an intruder who reads every command line, and
    tries each word of them as the plant's password, cannot join the router."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "formation", "run", "ch3_consensus", "--auth", "--quiet"]
    cmd += ["--out", str(out), "--no-report", "--set", "time.duration_s=20"]
    launcher = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: (out / "trace.msgpack").exists(), 60, "the run to start")
        passwords = set(credentials(out).values())
        lines = []
        for pid in [launcher.pid, *_children(launcher.pid)]:
            try:
                lines.append(
                    Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
                )
            except OSError:
                pass
        assert len(lines) >= 9  # the launcher, the router, the plant, the reference, six agents
        assert any("--password-file" in line for line in lines)
        for line in lines:
            assert not any(pw in line for pw in passwords), line
        for f in (out / "secrets").iterdir():
            assert f.stat().st_mode & 0o077 == 0 and f.read_text().strip() in passwords
        endpoint = next(w for line in lines for w in line.split() if w.startswith("tcp/127.0.0.1:"))
        words = {w for line in lines for w in line.split()}
        with ThreadPoolExecutor(16) as pool:  # (each refused attempt waits its 2 s timeout)
            assert not any(pool.map(lambda w: try_open(endpoint, "plant", w), words))
    finally:
        done = launcher.communicate(timeout=120)
    assert launcher.returncode == 0, done[1]
    manifest = (out / "manifest.json").read_text()
    assert not any(pw in manifest for pw in passwords)
