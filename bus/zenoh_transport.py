"""The zenoh transport: the only module of the project that imports zenoh.

Publishers are reliable with congestion control BLOCK (lockstep traffic is never dropped
silently) and express (no batching delay). Subscriber and liveliness callbacks run on
zenoh's receiving thread (``indirect=False``) and call the node's handler there, under the
transport's one lock; ``poll`` only waits (for deadlines and signals, which the caller
handles under the same lock). So a node is never entered by two threads at once, and a
message costs no thread hand-off.

zenoh reads every link of a process on one thread, which also runs the handlers
(``DEFAULT_RUNTIME``, unless ``ZENOH_RUNTIME`` says otherwise); a second thread writes. The
handlers are serialised by the lock and the GIL anyway, and every thread hand-off costs a
context switch, which on a machine with fewer cores than processes is much of a message's cost.
"""

from __future__ import annotations

import ctypes
import json
import os
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from threading import get_ident
from typing import Any, Final

import zenoh

from bus.config import BusConfig
from bus.transport import PayloadHandler, Publisher, TokenHandler, TransportBase
from primitives.errors import BusError

# a router watching a run's end ends this long after the plant went at the latest (the others'
# last messages: their final reports, their own ends)
ROUTER_LINGER_S: Final = 10.0


def zenoh_config(bc: BusConfig) -> zenoh.Config:
    """Build the session config: file first, then the flags, multicast scouting off."""
    try:
        conf = zenoh.Config.from_file(str(bc.config_file)) if bc.config_file else zenoh.Config()
    except Exception as exc:  # noqa: BLE001 - zenoh raises ZError; anything here is a bad file
        raise BusError(f"zenoh config {bc.config_file}: {exc}") from None

    def put(key: str, value: Any, secret: bool = False) -> None:
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as exc:  # noqa: BLE001 - ZError for a bad key or value
            shown = "(a secret)" if secret else repr(value)
            raise BusError(f"zenoh config {key} = {shown}: {exc}") from None

    put("mode", bc.mode)
    if bc.config_file is None:
        put("scouting/multicast/enabled", False)
        # open() returns at once instead of waiting 500 ms for peers that may not listen yet:
        # the start barrier (liveliness tokens) is what waits for them
        put("scouting/delay", 0)
    # Gossip stays on either way: zenoh 1.10 peers need it to de-duplicate declarations that
    # reach them by several paths (without it, tokens and subscribers were dropped in our
    # meshed layouts, and zenoh warns "cannot de-duplicate data traversing region gateways").
    # With explicit links only, gossip must not dial the peers it learns of.
    put("scouting/gossip/enabled", True)
    if not bc.gossip:
        put("scouting/gossip/autoconnect", {"router": [], "peer": []})
    if bc.connect:
        put("connect/endpoints", list(bc.connect))
        if bc.mode == "client":  # wait for the router to come up (processes start in any order)
            put("connect/timeout_ms", 30_000)
        if bc.mode == "client" or bc.config_file is None:
            # processes start in any order: dial a peer that is not listening yet again soon
            # (zenoh's default waits 1 s, then 2 s, 4 s), so a run starts when the last one is up
            put(
                "connect/retry",
                {"period_init_ms": 50, "period_max_ms": 250, "period_increase_factor": 1.5},
            )
    if bc.listen:
        put("listen/endpoints", list(bc.listen))
    if bc.lease_ms is not None:
        put("transport/link/tx/lease", bc.lease_ms)
    if bc.user is not None:
        put("transport/auth/usrpwd/user", bc.user)
        put("transport/auth/usrpwd/password", bc.secret(), secret=True)
    if bc.auth_file is not None:
        put("transport/auth/usrpwd/dictionary_file", str(bc.auth_file))
    if bc.tls_ca is not None:
        put("transport/link/tls/root_ca_certificate", str(bc.tls_ca))
    if bc.tls_cert is not None and bc.tls_key is not None:
        side = "listen" if bc.listen else "connect"
        put(f"transport/link/tls/{side}_certificate", str(bc.tls_cert))
        put(f"transport/link/tls/{side}_private_key", str(bc.tls_key))
        if (
            bc.tls_ca is not None
        ):  # both sides verify each other (the router names clients by certificate)
            put("transport/link/tls/enable_mtls", True)
    if bc.acl_file is not None:
        try:
            put("access_control", json.loads(bc.acl_file.read_text()))
        except (OSError, ValueError) as exc:
            raise BusError(f"access-control file {bc.acl_file}: {exc}") from None
    return conf


# zenoh's acceptor and network runtimes own the sockets of the links they open: by default a
# message wakes their thread, which wakes the rx thread that decodes it and runs the handler.
# Handed over to the rx runtime, one thread reads and handles: a context switch less per
# message, which on a machine with fewer cores than processes is much of a message's cost. The
# transmit runtime keeps its own thread: handed over as well, a client session's traffic never
# left, and a peer session that another joined mid-run could stall the run.
DEFAULT_RUNTIME = (
    "(rx: (worker_threads: 1), tx: (worker_threads: 1), acc: (handover: rx), net: (handover: rx))"
)


def _open_session(conf: zenoh.Config) -> zenoh.Session:
    """Open a session with zenoh's threads as ``DEFAULT_RUNTIME`` says (unless ``ZENOH_RUNTIME``
    does) and zenoh's own log (``RUST_LOG=zenoh=debug`` shows it on stderr).

    zenoh reads ``ZENOH_RUNTIME`` once, when the process's first session starts; the variable
    is set for that moment only, so what a user sets reaches the processes this one starts (a
    launcher's, a test's) and nothing else does."""
    mine = "ZENOH_RUNTIME" not in os.environ
    if mine:
        os.environ["ZENOH_RUNTIME"] = DEFAULT_RUNTIME
    zenoh.try_init_log_from_env()
    try:
        return zenoh.open(conf)
    finally:
        if mine:
            os.environ.pop("ZENOH_RUNTIME", None)


def run_router(
    config: BusConfig, should_stop: Any, ready: Any = None, until_gone: str | None = None
) -> None:
    """A zenoh router (a session in router mode) until ``should_stop()`` is true, or, with
    ``until_gone`` (a liveliness token's key: a run's plant), until that token has come and
    gone and the other tokens under it (the run's processes, ``until_gone``'s prefix) have gone
    too, or ``ROUTER_LINGER_S`` after it: a router started for one run ends with the run.

    Clients connect to it; it routes between them (no zenohd needed).
    """
    from dataclasses import replace

    conf = zenoh_config(replace(config, mode="router"))
    try:
        session = _open_session(conf)
    except Exception as exc:  # noqa: BLE001 - ZError: port in use, bad endpoint
        raise BusError(
            f"cannot start the zenoh router (listen {list(config.listen)}): {exc}"
        ) from None
    seen: dict[str, bool] = {}  # token -> present
    gone_at: list[float] = []
    lock = threading.Lock()
    try:
        if until_gone is not None:
            prefix = until_gone.split("/alive/", 1)[0]

            def on_token(sample: zenoh.Sample) -> None:
                key, present = str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT
                with lock:
                    seen[key] = present
                    if key == until_gone and not present and not gone_at:
                        gone_at.append(time.monotonic())

            watch = session.liveliness().declare_subscriber(
                f"{prefix}/alive/*/*", zenoh.handlers.Callback(on_token), history=True
            )
        if ready is not None:
            ready()
        while not should_stop():
            threading.Event().wait(0.1)
            with lock:
                if gone_at and (
                    not any(seen.values()) or time.monotonic() > gone_at[0] + ROUTER_LINGER_S
                ):
                    return
    finally:
        if until_gone is not None:
            watch.undeclare()
        session.close()


class _Adopted:
    """The zenoh threads that hold a Python thread state of their own, and the last one seen
    (callbacks come on the same thread, message after message)."""

    def __init__(self) -> None:
        self.threads: set[int] = set()
        self.last = 0


_ADOPTED: Final = _Adopted()


def _adopt_thread() -> None:
    """Give the zenoh thread this runs on a Python thread state for the rest of its life.

    zenoh's threads are not Python threads: without this, every callback makes a fresh thread
    state and deletes it on return (with its frame stack), which costs more than many a handler.
    The state is made once per thread (``PyGILState_Ensure``, counted so that each callback's own
    acquire and release leave it in place) and is never released: zenoh's runtime keeps its few
    threads for the life of the process, and the interpreter frees every thread state at exit.
    Callbacks never run after their session is closed. (Measured in docs/performance.md.)
    """
    ident = get_ident()
    if ident == _ADOPTED.last:
        return
    if ident not in _ADOPTED.threads:
        _ADOPTED.threads.add(ident)
        ctypes.pythonapi.PyGILState_Ensure()
    _ADOPTED.last = ident


class ZenohTransport(TransportBase):
    """A zenoh session behind the ``Transport`` contract. Use as a context manager."""

    def __init__(self, config: BusConfig) -> None:
        try:
            self._session = _open_session(zenoh_config(config))
        except BusError:
            raise
        except Exception as exc:  # noqa: BLE001 - ZError from open (bad endpoint, port in use)
            raise BusError(
                f"cannot open a zenoh session ({config.mode}, listen {list(config.listen)}, "
                f"connect {list(config.connect)}): {exc}"
            ) from None
        self._lock = threading.RLock()
        self._activity = threading.Event()
        self._entities: list[Any] = []
        self._tokens: dict[str, Any] = {}
        self._subscriptions: list[str] = []
        self._publications: list[str] = []
        self.closed = False

    @property
    def zid(self) -> str:
        return str(self._session.zid())

    def publisher(self, key: str) -> Publisher:
        """zenoh's own publisher: its ``put(payload)`` is the ``Publisher`` contract (a wrapper
        would cost a call per message)."""
        pub = self._session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            express=True,
        )
        self._entities.append(pub)
        self._publications.append(key)
        return pub

    @contextmanager
    def locked(self) -> Iterator[None]:
        """Hold the lock the handlers run under (for work outside a handler)."""
        with self._lock:
            yield

    def subscribe(self, key: str, handler: PayloadHandler) -> None:
        acquire, release = self._lock.acquire, self._lock.release  # bound once, not per message
        exact = "*" not in key  # then every sample's key is this one: skip converting it

        def on_sample(sample: zenoh.Sample) -> None:
            _adopt_thread()
            data = sample.payload.to_bytes()
            acquire()
            try:
                if not self.closed:
                    handler(key if exact else str(sample.key_expr), data)
            finally:
                release()

        sub = self._session.declare_subscriber(
            key, zenoh.handlers.Callback(on_sample, indirect=False)
        )
        self._entities.append(sub)
        self._subscriptions.append(key)

    def declare_token(self, key: str) -> None:
        token = self._session.liveliness().declare_token(key)
        self._entities.append(token)
        self._tokens[key] = token

    def undeclare_token(self, key: str) -> None:
        token = self._tokens.pop(key, None)
        if token is not None and not self.closed:
            self._entities.remove(token)
            token.undeclare()

    def watch_tokens(self, key_expr: str, handler: TokenHandler) -> None:
        lock = self._lock
        activity = self._activity

        def on_sample(sample: zenoh.Sample) -> None:
            _adopt_thread()
            alive = sample.kind == zenoh.SampleKind.PUT
            with lock:
                if not self.closed:
                    handler(str(sample.key_expr), alive)
            activity.set()

        sub = self._session.liveliness().declare_subscriber(
            key_expr, zenoh.handlers.Callback(on_sample, indirect=False), history=True
        )
        self._entities.append(sub)
        self._subscriptions.append(f"liveliness:{key_expr}")

    def poll(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s``, or until a liveliness change or ``wake``; True if one came.

        Data handlers do not wake the caller (a wake-up per message costs a context switch);
        the node calls ``wake`` when what the caller waits for changes (it finished, or its
        next deadline moved earlier).
        """
        happened = self._activity.wait(timeout_s) if timeout_s > 0 else self._activity.is_set()
        self._activity.clear()
        return happened

    def wake(self) -> None:
        self._activity.set()

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
        for e in self._entities[::-1]:  # (not reversed(): mypyc 2.4 fails on it)
            try:
                e.undeclare()
            except Exception:  # noqa: BLE001, S110 - closing anyway: what is left goes with the session
                pass
        self._entities.clear()
        self._session.close()
