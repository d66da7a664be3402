"""Zenoh session helpers: the standard flags of zenoh's own examples, one way to open a session.

`--connect`, `--listen`, `--mode`, `--zenoh-config`, `--no-multicast-scouting`, as in the
zenoh-python examples. Everything an agent publishes goes through a session opened here.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import time
from dataclasses import dataclass, field

import zenoh

from . import messages
from .errors import UserError

# where in zenoh's Rust sources an error was raised (" at /root/.cargo/.../orchestrator.rs:447."):
# no help to whoever reads the message
_RUST_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?")


@dataclass
class BusOptions:
    mode: str = "peer"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config_file: str | None = None
    multicast_scouting: bool = True

    def config(self) -> zenoh.Config:
        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        if self.mode:
            conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        if not self.multicast_scouting:
            conf.insert_json5("scouting/multicast/enabled", "false")
        return conf


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=["peer", "client"], default=None,
                   help="zenoh session mode (default: peer, or the config file's)")
    g.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7448 (repeatable)")
    g.add_argument("-c", "--zenoh-config", default=None, metavar="FILE",
                   help="zenoh configuration file (JSON5); flags given here override it")
    g.add_argument("--no-multicast-scouting", action="store_true",
                   help="disable UDP multicast discovery (use explicit endpoints)")


def options_from_args(args: argparse.Namespace) -> BusOptions:
    return BusOptions(
        mode=args.mode or ("" if args.zenoh_config else "peer"),
        connect=list(args.connect),
        listen=list(args.listen),
        config_file=args.zenoh_config,
        multicast_scouting=not args.no_multicast_scouting,
    )


def open_session(options: BusOptions) -> zenoh.Session:
    """Open a zenoh session; raise a clear error (what failed, what to check) if it cannot."""
    try:
        return zenoh.open(options.config())
    except zenoh.ZError as e:
        raise SessionError(
            f"cannot open a zenoh session ({_RUST_LOCATION.sub('', str(e)).strip()}); check the "
            f"--connect/--listen endpoints, that a router is running if you connect as a client, and the "
            f"--zenoh-config file"
        ) from None


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_options(listen_port: int | None = None, connect_ports: tuple[int, ...] = ()) -> BusOptions:
    """Peer options for an embedded bus on loopback: explicit endpoints, no multicast scouting."""
    return BusOptions(
        mode="peer",
        listen=[f"tcp/127.0.0.1:{listen_port}"] if listen_port else [],
        connect=[f"tcp/127.0.0.1:{p}" for p in connect_ports],
        multicast_scouting=False,
    )


def put(session_or_publisher, key_or_message, message: messages.Message | None = None, **kw) -> None:
    """Publish a message with its encoding set: put(session, key, msg) or put(publisher, msg)."""
    if message is None:
        msg = key_or_message
        session_or_publisher.put(messages.encode(msg), encoding=messages.encoding_for(type(msg)), **kw)
    else:
        session_or_publisher.put(key_or_message, messages.encode(message),
                                 encoding=messages.encoding_for(type(message)), **kw)


def put_estop(session: zenoh.Session, agent_id: str, message: messages.Message) -> None:
    """The emergency stop as a put: express, real-time priority, never dropped (the agent's estop
    subscriber acts on it even while its queryables are busy)."""
    from . import keys

    put(session, keys.command(agent_id, "estop"), message, priority=zenoh.Priority.REAL_TIME, express=True,
        congestion_control=zenoh.CongestionControl.BLOCK)


def reply(query: zenoh.Query, message: messages.Message) -> None:
    """Reply to a query with a message, on the query's own key."""
    query.reply(query.key_expr, messages.encode(message), encoding=messages.encoding_for(type(message)))


def reply_error(query: zenoh.Query, error: str, code: str = "malformed", sender: str = "") -> None:
    query.reply_err(messages.error_reply(error, code, sender), encoding=messages.ENCODING_JSON)


def query_payload(query: zenoh.Query) -> bytes:
    return query.payload.to_bytes() if query.payload is not None else b""


def request(session: zenoh.Session, key: str, message: messages.Message | None,
            reply_type: type[messages.M], timeout_s: float = 5.0) -> messages.M:
    """Send a query and decode the first reply as reply_type.

    Raises RemoteError with the agent's error text for an error reply, TimeoutError if nobody
    answers (NotAnsweredError if a queryable received the query but did not answer in time). A query that reached no queryable at all is sent again until the timeout: a session
    that has just opened (or a link that has just come back) may not know the routes yet, and a
    query nobody received cannot have had any effect.
    """
    kw = {}
    if message is not None:
        kw = dict(payload=messages.encode(message), encoding=messages.encoding_for(type(message)))
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        for r in session.get(key, timeout=max(0.05, remaining), **kw):
            if r.ok is not None:
                return messages.decode(reply_type, r.ok.payload, r.ok.encoding)
            try:
                err = messages.decode(messages.ErrorReply, r.err.payload)
                raise RemoteError(err.error, err.code)
            except messages.MessageError:
                text = r.err.payload.to_bytes().decode(errors="replace")
                if text == "Timeout" and not str(r.err.encoding).startswith(messages.ENCODING_JSON):
                    # zenoh's own error reply (zenoh/string or zenoh/bytes) when a queryable did not
                    # answer within the timeout; agents' errors are JSON ErrorReply messages
                    raise NotAnsweredError(
                        f"no reply on {key} within {timeout_s:.1f} s (it is there but did not answer)") from None
                raise RemoteError(text, "unknown") from None
        if deadline - time.monotonic() <= 0.1:
            raise TimeoutError(f"no reply on {key} within {timeout_s:.1f} s (is the agent running and reachable?)")
        time.sleep(0.1)


class SessionError(UserError, RuntimeError):
    """No zenoh session could be opened (the message says what to check)."""


class NotAnsweredError(TimeoutError):
    """A queryable received the query but did not answer within the timeout."""


class RemoteError(RuntimeError):
    def __init__(self, error: str, code: str = "unknown"):
        super().__init__(error)
        self.code = code
