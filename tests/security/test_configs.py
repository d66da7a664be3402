"""The shipped zenoh configurations: parseable by zenoh, the dev example identical in policy to the
production router, loopback-only, mutual TLS everywhere, generated credentials never committed."""

import json
import os
import subprocess

import pytest
import zenoh

from tests.faults.procs import ROOT

from .conftest import DEV, ROLES

pytestmark = pytest.mark.security
PROD = ROOT / "deploy" / "zenoh" / "router.json5"


def _get(path, key):
    return json.loads(zenoh.Config.from_file(str(path)).get_json(key))


def test_dev_and_production_routers_enforce_the_same_policy():
    acl = _get(PROD, "access_control")
    assert acl == _get(DEV / "router.json5", "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    # Commanding rules are granted to the optimizer and operator subjects only.
    command_rules = {r["id"] for r in acl["rules"] if "query" in r["messages"] and "ingress" in r["flows"]
                     and any("/cmd/" in k or "eval/submit" in k or "/operator" in k for k in r["key_exprs"])}
    holders = {s for p in acl["policies"] if set(p["rules"]) & command_rules for s in p["subjects"]}
    assert command_rules and holders == {"optimizer", "operator"}
    for path in (PROD, DEV / "router.json5"):
        assert _get(path, "mode") == "router"
        tls = _get(path, "transport/link/tls")
        assert tls["enable_mtls"] is True and tls["root_ca_certificate"]
        assert all(e.startswith("tls/") for e in _get(path, "listen/endpoints"))
        assert _get(path, "scouting/multicast/enabled") is False


@pytest.mark.parametrize("role", ROLES)
def test_dev_clients_are_mutual_tls_clients_of_the_loopback_router(role):
    path = DEV / f"{role}.json5"
    assert _get(path, "mode") == "client"
    assert _get(path, "connect/endpoints") == ["tls/127.0.0.1:7447"]
    tls = _get(path, "transport/link/tls")
    assert tls["enable_mtls"] is True and tls["connect_certificate"] == f"credentials/{role}.pem"
    assert tls["connect_private_key"] == f"credentials/{role}-key.pem"


def test_generated_credentials_are_ignored_by_git():
    assert os.access(DEV / "make-credentials.sh", os.X_OK)
    for name in ("credentials/ca.pem", "credentials/optimizer-key.pem", "credentials/users.txt", "x.password"):
        r = subprocess.run(["git", "check-ignore", "-q", str(DEV / name)], cwd=ROOT)
        assert r.returncode == 0, f"{name} is not git-ignored"
