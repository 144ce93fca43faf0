"""The middleware between the controller and a rig: Zenoh, peer to peer, on endpoints named on the command line.

Each side opens one Zenoh session in *peer* mode with multicast and gossip scouting off, so it talks to the
endpoints it was given and to nothing else it might discover: the server listens (``--listen``, default
``tcp/127.0.0.1:7447``, loopback) and the rig connects to it (``--connect``; it retries until the other side is up).
A listen endpoint that cannot be bound fails the start (``listen/exit_on_failure``) instead of running deaf.

Security: ``--zenoh-config FILE`` starts from a Zenoh JSON5 configuration (TLS certificates, access control,
authentication: ``swingrl rig secure`` writes one per side) and sets the endpoints, the peer mode and the
scouting above on top of it. An endpoint off loopback that is neither ``tls/`` nor ``quic/`` is refused unless
``--insecure``: a plain TCP port on a network obeys whoever reaches it.

Messages (:mod:`swingrl.rig.messages`, JSON) travel under ``swingrl/<rig>/<kind>``: the rig publishes
``proprio``, ``camera``, ``context``, ``estop`` and ``trial``; the controller publishes ``command``. A key carries
one kind; the receiver still checks the payload's own ``kind`` (:func:`decode_as`). Publishers are *express*
(sent at once, not batched with the next message): a 10 Hz loop has nothing to batch, and batching costs latency.
"""

from __future__ import annotations

import ipaddress
import json
import re
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import zenoh

from swingrl.rig import messages

DEFAULT_RIG = "sim"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
RIG_INPUTS = ("proprio", "camera", "camera_alive", "context", "estop", "trial")  # rig → controller
CONTROLLER_OUTPUTS = ("command",)  # controller → rig
CAMERA_IMAGES = ("image",)  # rig cameras → perception (swingrl.rig.images, not a message)
# Zenoh drops an express sample when its queue is congested by default. A dropped rig input silently changes what
# the controller estimates (the step's proprio or wind is missing), so rig inputs wait for the queue; a command
# never waits: the next tick's supersedes it, and it expires anyway
# An image is dropped too: the next frame supersedes it, and perception counts the frame it never got.
CONGESTION = {kind: zenoh.CongestionControl.BLOCK for kind in RIG_INPUTS} | {
    kind: zenoh.CongestionControl.DROP for kind in CONTROLLER_OUTPUTS + CAMERA_IMAGES}
_RIG_NAME = re.compile(r"[A-Za-z0-9_.-]+")  # one key chunk: no "/", and none of Zenoh's wildcards "*", "$", "?", "#"
ENCRYPTED_PROTOCOLS = ("tls", "quic")  # links that carry TLS: encrypted, and authenticated with certificates
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe")  # links with no network address: this machine only


def key(rig: str, kind: str) -> str:
    """The key expression of one message kind of one rig: ``swingrl/<rig>/<kind>``."""
    if not _RIG_NAME.fullmatch(rig):
        raise ValueError(f"rig name must be letters, digits, '_', '.' or '-' (one key chunk), got {rig!r}")
    if kind not in messages.MESSAGES and kind not in CAMERA_IMAGES:
        raise ValueError(f"unknown message kind {kind!r}; known: {', '.join((*messages.MESSAGES, *CAMERA_IMAGES))}")
    return f"swingrl/{rig}/{kind}"


def decode_as(kind: str, payload: bytes):
    """The message of a payload received on the key of ``kind``; a payload of another kind is a MessageError."""
    message = messages.decode(payload)
    if messages.KIND[type(message)] != kind:
        raise messages.MessageError(f"a {messages.KIND[type(message)]} message on the {kind} key")
    return message


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh endpoint ``proto/host:port?…#…`` (``[v6]`` without its brackets; "" if none)."""
    address = endpoint.partition("/")[2].split("?")[0].split("#")[0]
    if address.startswith("["):
        return address[1:].partition("]")[0]
    return address.rpartition(":")[0] if ":" in address else address


def is_loopback(host: str) -> bool:
    """Whether a host names this machine only: ``localhost``, 127.0.0.0/8 or ::1."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # another host name: it may resolve anywhere
        return False


def check_endpoint(endpoint: str, insecure: bool = False) -> None:
    """ValueError unless ``endpoint`` is encrypted (``tls/``, ``quic/``), local to this machine (loopback, a Unix
    socket or pipe), or ``insecure`` is given."""
    protocol = endpoint.partition("/")[0]
    if insecure or protocol in ENCRYPTED_PROTOCOLS or protocol in LOCAL_PROTOCOLS:
        return
    if protocol in ("tcp", "udp", "ws") and is_loopback(endpoint_host(endpoint)):
        return
    raise ValueError(f"{endpoint} is reachable off this machine without TLS, so anyone who reaches it is obeyed: "
                     "use a tls/ endpoint with --zenoh-config (swingrl rig secure), or pass --insecure")


def load_config(path: Path, flag: str = "--zenoh-config") -> zenoh.Config:
    """A user's Zenoh configuration file (JSON5, JSON or YAML); ValueError in one line naming it."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{flag} {path}: no such file")
    try:
        return zenoh.Config.from_file(str(path))
    except (zenoh.ZError, OSError, ValueError) as err:
        raise ValueError(f"{flag} {path}: {_one_line(err)}") from None


def session_config(listen: Iterable[str] = (), connect: Iterable[str] = (), zenoh_config: Path | None = None,
                   insecure: bool = False) -> zenoh.Config:
    """A peer-mode Zenoh configuration on exactly these endpoints, with no scouting.

    With ``zenoh_config`` (a Zenoh configuration file) its settings are kept (TLS, access control, authentication,
    buffers, …), but its ``mode``, ``listen/endpoints``, ``connect/endpoints`` and scouting are replaced by these:
    the endpoints given on the command line win, so one file serves any port. An endpoint off loopback without
    TLS is a ValueError unless ``insecure`` (:func:`check_endpoint`)."""
    listen, connect = list(listen), list(connect)
    if not listen and not connect:
        raise ValueError(f"give a --listen or --connect endpoint, e.g. {DEFAULT_ENDPOINT}")
    config = zenoh.Config() if zenoh_config is None else load_config(zenoh_config)
    settings = {
        "mode": "peer",
        "listen/endpoints": listen,
        "listen/exit_on_failure": True,
        "connect/endpoints": connect,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
    }
    for name, value in settings.items():
        try:
            config.insert_json5(name, json.dumps(value))
        except zenoh.ZError as err:
            raise ValueError(f"bad Zenoh setting {name}={value}: {_first_line(err)}") from None
    for endpoint in listen + connect:  # after Zenoh has checked their form
        check_endpoint(endpoint, insecure)
    return config


class Link:
    """One side of the wire: a Zenoh session with a publisher per kind it ``sends`` and a subscriber per kind it
    ``receives``. ``on_payload(kind, payload, arrival)`` runs on a Zenoh thread for every received sample, with
    ``arrival`` = ``clock()`` read first thing, so a receiver's queueing does not count as wire time."""

    def __init__(self, rig: str = DEFAULT_RIG, *, listen: Iterable[str] = (), connect: Iterable[str] = (),
                 sends: Iterable[str] = (), receives: Iterable[str] = (),
                 on_payload: Callable[[str, bytes, float], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, zenoh_config: Path | None = None,
                 insecure: bool = False):
        keys = {kind: key(rig, kind) for kind in (*sends, *receives)}
        config = session_config(listen, connect, zenoh_config, insecure)
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as err:
            raise ValueError(f"cannot open the Zenoh session: {_first_line(err)}") from None
        self._publishers = {kind: self.session.declare_publisher(keys[kind], express=True,
                                                                 congestion_control=CONGESTION[kind])
                            for kind in sends}
        self._subscribers = []
        for kind in receives:
            def deliver(sample, kind=kind):
                arrival = clock()
                on_payload(kind, sample.payload.to_bytes(), arrival)
            self._subscribers.append(self.session.declare_subscriber(keys[kind], deliver))

    def send(self, message) -> None:
        """Publish a message on its kind's key (a kind this link was not made to send is a KeyError)."""
        self._publishers[messages.KIND[type(message)]].put(messages.encode(message))

    def send_payload(self, kind: str, payload: bytes) -> None:
        """Publish raw bytes on a kind's key (tests and fault injection: a malformed payload)."""
        self._publishers[kind].put(payload)

    def wait_for_receiver(self, kind: str, timeout: float) -> None:
        """Block until some peer subscribes to what this link sends as ``kind`` (TimeoutError after ``timeout`` s
        of wall time): a message put before then is lost, as nobody is listening."""
        deadline = time.monotonic() + timeout
        while not self._publishers[kind].matching_status.matching:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no peer subscribed to {self._publishers[kind].key_expr} within {timeout:g} s")
            time.sleep(0.01)

    def send_until_unsubscribed(self, message, timeout: float, every: float = 0.5) -> None:
        """Send ``message`` every ``every`` s until no peer subscribes to its key any more (a stop request: the
        receiver leaves when it acts on it). A put just before a session closes may never leave the process, so
        a last message is confirmed this way, not assumed. TimeoutError after ``timeout`` s of wall time."""
        publisher = self._publishers[messages.KIND[type(message)]]
        deadline = time.monotonic() + timeout
        while publisher.matching_status.matching:
            if time.monotonic() > deadline:
                raise TimeoutError(f"a peer still subscribes to {publisher.key_expr} after {timeout:g} s")
            self.send(message)
            resend = time.monotonic() + every
            while publisher.matching_status.matching and time.monotonic() < resend:
                time.sleep(0.01)

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers = []
        self.session.close()

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _one_line(err: Exception) -> str:
    """An error of several lines (a parser's, with its caret drawing) as one, without the Rust source location."""
    return " ".join(str(err).split()).split(" at /")[0]


def _first_line(err: Exception) -> str:
    """Zenoh's error text: its inner message if it wraps one, without the Rust source location it appends."""
    text = str(err).splitlines()[0]
    inner = re.search(r'msg: "(.*?)"', text)
    return (inner.group(1) if inner else text).split(" at /")[0]
