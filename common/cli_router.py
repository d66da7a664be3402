"""Run a zenoh router in this Python process (for machines without zenohd).

It takes the same JSON5 configuration as zenohd (TLS, user/password, access control); flags given
on the command line override the file. Stops cleanly on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import signal
import threading

EXAMPLES = """examples:
  dyret router --listen tcp/127.0.0.1:7447 --no-multicast-scouting
  dyret router --zenoh-config deploy/zenoh/dev/router.json5
"""


def configure(parser):
    from .bus import add_bus_arguments

    add_bus_arguments(parser)


def run(args) -> int:
    from .bus import open_session, options_from_args

    options = options_from_args(args)
    options.mode = "router"
    if not options.listen and not options.config_file:
        options.listen = ["tcp/127.0.0.1:7447"]
    session = open_session(options)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    where = ", ".join(options.listen) if options.listen else f"the endpoints of {options.config_file}"
    print(f"dyret router {session.zid()} listening on {where}; Ctrl-C to stop", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    session.close()
    return 0
