"""The shipped zenoh configurations: parseable by zenoh, the dev example identical in policy to the
production router, loopback-only, mutual TLS everywhere, generated credentials never committed."""

import importlib.util
import json
import os
import subprocess
import sys

import pytest
import zenoh

from common import keys
from tests.procs import ROOT

from .conftest import DEV, IDENTITIES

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


@pytest.mark.parametrize("role", IDENTITIES)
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


# --- per-agent identities (S5): the routers' rules and the clients are make-acl.py's output ----
MAKE_ACL = ROOT / "deploy" / "zenoh" / "make-acl.py"
DEV_AGENTS = ["robot-1", "sim-1", "sim-2"]


def _make_acl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(MAKE_ACL), *args], capture_output=True, text=True, timeout=30)


@pytest.mark.parametrize("path", [PROD, DEV / "router.json5"], ids=["production", "dev"])
def test_routers_hold_the_generated_rules_for_the_dev_agents(path):
    r = _make_acl("router", str(path), "--check")
    assert r.returncode == 0, r.stderr
    assert f"make-acl.py for the agents: {' '.join(DEV_AGENTS)}\n" in path.read_text()
    # ...and --check does fail when the file is not the output (here: for one agent more).
    other = _make_acl("router", str(path), "--agents", *DEV_AGENTS, "sim-3", "--check")
    assert other.returncode == 1 and "--agents robot-1 sim-1 sim-2 sim-3" in other.stderr


def test_each_agent_may_put_and_serve_only_under_its_own_id():
    acl = _get(DEV / "router.json5", "access_control")
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    speaking = {"put", "delete", "liveliness_token", "declare_queryable", "reply"}
    agent_subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"] if s["id"].startswith("agent-")}
    assert sorted(cn for cns in agent_subjects.values() for cn in cns) == sorted(DEV_AGENTS)
    for policy in acl["policies"]:
        cns = [cn for s in policy["subjects"] for cn in subjects[s]["cert_common_names"]]
        for rule in (rules[r] for r in policy["rules"]):
            if "ingress" not in rule["flows"] or not speaking & set(rule["messages"]):
                continue
            if set(cns) <= {"optimizer", "operator"}:  # the roles that command and serve runs
                continue
            assert len(cns) == 1 and cns[0] in DEV_AGENTS, (policy["id"], rule["id"])
            own = f"dyret/v1/agents/{cns[0]}"
            assert all(k == own or k.startswith(own + "/") for k in rule["key_exprs"]), rule


def test_dev_client_configs_are_the_generated_ones():
    for name in IDENTITIES:
        r = _make_acl("client", name)
        assert r.returncode == 0, r.stderr
        assert (DEV / f"{name}.json5").read_text() == r.stdout, f"{name}.json5: run make-acl.py client {name}"
    assert not (DEV / "robot.json5").exists()


def test_agent_ids_are_the_bus_slugs():
    spec = importlib.util.spec_from_file_location("make_acl", MAKE_ACL)
    make_acl = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_acl)
    for name in ["sim-1", "robot-1", "a", "x" * 63, "0abc", "", "Sim", "a/b", "*", "**", "$x", "-a", "x" * 64,
                 "a b", "sim-1\n", "é", "CN=x"]:
        try:
            keys.check_slug(name)
            ok = True
        except ValueError:
            ok = False
        assert (make_acl.SLUG.fullmatch(name) is not None) == ok, name
    for role in ("optimizer", "operator", "viewer", "router"):
        r = _make_acl("check-id", role)
        assert r.returncode == 1 and "role" in r.stderr
    bad = _make_acl("check-id", "sim/1")
    assert bad.returncode == 1 and "slug" in bad.stderr
    assert _make_acl("check-id", "sim-7").returncode == 0
