"""Two network namespaces joined by a veth pair, made by the test (root and `ip` needed).

Traffic between them stays inside the namespaces: nothing reaches the machine's own interfaces or
any real network. `entered(name)` switches the calling thread into a namespace; sockets created
there stay in it after the thread switches back, so an in-process server and client can live on
two "machines".
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from contextlib import contextmanager
from types import SimpleNamespace

import pytest

CLONE_NEWNET = 0x40000000
CLIENT_IP, SERVER_IP = "198.18.0.1", "198.18.0.2"  # RFC 2544 benchmarking range, a /30 of our own
_libc = ctypes.CDLL(None, use_errno=True)


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if done.returncode:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


def _setns(fd: int) -> None:
    if _libc.setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"setns: {os.strerror(err)}")


@contextmanager
def entered(name: str):
    """Run the block with this thread in network namespace `name`, then return to the old one."""
    with open("/proc/thread-self/ns/net") as home, open(f"/run/netns/{name}") as target:
        _setns(target.fileno())
        try:
            yield
        finally:
            _setns(home.fileno())


@contextmanager
def veth_pair():
    """Namespaces `client` (CLIENT_IP) and `server` (SERVER_IP) on one /30 link; removed afterwards."""
    if shutil.which("ip") is None:
        pytest.skip("needs the `ip` command (iproute2) to create network namespaces")
    tag = f"dyret{os.getpid()}"
    ns = SimpleNamespace(client=f"{tag}c", server=f"{tag}s", client_ip=CLIENT_IP, server_ip=SERVER_IP)
    made = []
    try:
        for name in (ns.client, ns.server):
            _ip("netns", "add", name)
            made.append(name)
        _ip("link", "add", f"{tag}c", "netns", ns.client, "type", "veth", "peer", "name", f"{tag}s", "netns", ns.server)
        for name, ip in ((ns.client, CLIENT_IP), (ns.server, SERVER_IP)):
            _ip("-n", name, "addr", "add", f"{ip}/30", "dev", name)
            _ip("-n", name, "link", "set", name, "up")
            _ip("-n", name, "link", "set", "lo", "up")
        yield ns
    finally:
        for name in made:
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)
