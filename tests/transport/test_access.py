"""kb/zenoh/secure.json5 and :mod:`layers.transport.access`: paths, credentials, and the access
rules read as the router applies them (allow lists per user, default deny)."""

from __future__ import annotations

import json

import pytest
import zenoh

from layers.transport import keyexpr, registry
from layers.transport.access import (
    USERS, AccessError, apply_credentials, link_protocol, read_dictionary, resolve_paths, shipped_config,
    write_dictionary,
)
from layers.transport.zenoh_bus import ConfigError, zenoh_config

OWNERS = {"control/skill/drive/goal": "sequencer", "filter/belief": "filter", "reasoner/decision": "reasoner",
          "reasoner/decide": "reasoner", "faults/inject/f1": {"launch", "inject"}}


def _acl() -> dict:
    return json.loads(zenoh.Config.from_json5(shipped_config().read_text()).get_json("access_control"))


def senders(acl: dict, key: str, message: str = "put") -> set[str]:
    """The users the router lets send ``message`` on ``key`` (ingress; default deny)."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    out = set()
    for policy in acl["policies"]:
        for rule in (rules[r] for r in policy["rules"]):
            if "ingress" in rule["flows"] and message in rule["messages"] and rule["permission"] == "allow" \
                    and any(keyexpr.includes(k, key) for k in rule["key_exprs"]):
                for s in policy["subjects"]:
                    out.update(subjects[s]["usernames"])
    return out


def test_only_the_owner_sends_a_guarded_key():
    acl = _acl()
    assert acl["enabled"] and acl["default_permission"] == "deny"
    for rel, owner in OWNERS.items():
        for message in ("put", "reply", "declare_queryable"):
            assert senders(acl, f"robot/{rel}", message) == (owner if isinstance(owner, set) else {owner}), (rel, message)


def test_a_wildcard_put_is_nobodys():
    assert senders(_acl(), "robot/**") == set()
    assert senders(_acl(), "robot/control/skill/*/goal") == {"sequencer"}


def test_every_stream_has_a_sender_and_every_user_a_subject():
    acl = _acl()
    for s in registry.STREAMS:
        if s.pattern in ("replay/control",):     # replay is not a process of the secured system
            continue
        key = "robot/" + s.pattern.replace("**", "x/y").replace("*", "x")
        if s.pattern == "diagnostics/*":
            key = "robot/diagnostics/filter"
        if s.pattern == "faults/**":
            key = "robot/faults/effect/sim/f1"
        assert senders(acl, key), s.pattern
    assert sorted(u for s in acl["subjects"] for u in s["usernames"]) == sorted(USERS)
    for user in USERS:   # each sends its diagnostics and its liveliness token, and nobody else's
        assert senders(acl, f"robot/diagnostics/{user}") == {user}
        assert senders(acl, f"robot/alive/{user}", "liveliness_token") == {user}


def test_the_shipped_config_keeps_the_network_rules():
    config = zenoh.Config.from_json5(shipped_config().read_text())
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("transport/link/protocols")) == ["tls"]
    for e in json.loads(config.get_json("connect/endpoints")):
        assert e.startswith("tls/127.0.0.1:")
    assert link_protocol(shipped_config()) == "tls" and link_protocol(None) == "tcp"


def _config(tmp_path, users: dict[str, str] | None = None):
    (tmp_path / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in (users or {"filter": "pw1"}).items()))
    path = tmp_path / "c.json5"
    path.write_text('{transport: {auth: {usrpwd: {dictionary_file: "users.txt"}},'
                    ' link: {tls: {root_ca_certificate: "certs/ca.pem"}}}, access_control: {enabled: true}}')
    return path


def test_paths_are_relative_to_the_file_and_a_process_is_its_user(tmp_path):
    path = _config(tmp_path)
    c = zenoh_config("client", config_file=path, process="filter")
    get = lambda k: json.loads(c.get_json(k))  # noqa: E731
    assert get("transport/link/tls/root_ca_certificate") == str(tmp_path / "certs" / "ca.pem")
    assert (get("transport/auth/usrpwd/user"), get("transport/auth/usrpwd/password")) == ("filter", "pw1")
    assert get("transport/auth/usrpwd/dictionary_file") is None     # the router's, not a client's
    assert get("access_control/enabled") is False                   # the router enforces it
    r = zenoh_config("router", config_file=path, process="router")
    assert json.loads(r.get_json("transport/auth/usrpwd/dictionary_file")) == str(tmp_path / "users.txt")
    assert json.loads(r.get_json("access_control/enabled")) is True
    assert json.loads(r.get_json("transport/auth/usrpwd/user")) is None


def test_a_process_without_a_user_is_named(tmp_path):
    path = _config(tmp_path, {"filter": "a", "reasoner": "b"})
    with pytest.raises(ConfigError, match=r"c\.json5: process 'filtre' has no user in .*users\.txt; did you mean 'filter'"):
        zenoh_config("client", config_file=path, process="filtre")


def test_a_malformed_dictionary_names_its_line(tmp_path):
    (tmp_path / "u.txt").write_text("a:1\n\nno colon here\n")
    with pytest.raises(AccessError, match=r"u\.txt:3: expected 'user:password'"):
        read_dictionary(tmp_path / "u.txt")
    with pytest.raises(AccessError, match=r"missing\.txt: cannot read"):
        read_dictionary(tmp_path / "missing.txt")


def test_written_dictionary_round_trips_with_distinct_private_passwords(tmp_path):
    table = write_dictionary(tmp_path / "users.txt")
    assert read_dictionary(tmp_path / "users.txt") == table
    assert set(table) == set(USERS) and len(set(table.values())) == len(USERS)
    assert (tmp_path / "users.txt").stat().st_mode & 0o077 == 0


def test_resolve_paths_leaves_absolute_paths(tmp_path):
    c = zenoh.Config()
    c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps("/etc/ca.pem"))
    resolve_paths(c, tmp_path)
    assert json.loads(c.get_json("transport/link/tls/root_ca_certificate")) == "/etc/ca.pem"


def test_layers_secure_writes_a_folder_that_configures_every_process(tmp_path):
    from layers.transport.access import write_secure_dir

    config = write_secure_dir(tmp_path / "sec")
    users = read_dictionary(tmp_path / "sec" / "users.txt")
    assert set(users) == set(USERS)
    for name in ("ca.pem", "router.pem", "router-key.pem"):
        assert (tmp_path / "sec" / "certs" / name).read_text().startswith("-----BEGIN")
    c = zenoh_config("client", config_file=config, process="sequencer")
    assert json.loads(c.get_json("transport/auth/usrpwd/password")) == users["sequencer"]
    assert json.loads(c.get_json("transport/link/tls/root_ca_certificate")) == str(tmp_path / "sec" / "certs" / "ca.pem")


EFFECT_REPORTERS = ("sim", "speech", "activity", "filter", "reasoner", "sequencer", "recorder", "viz")
"""The processes started by ``layers run``: each has a fault injector, which reports effects."""


def test_each_process_reports_fault_effects_as_itself_one_key_per_fault():
    acl = _acl()
    for process in EFFECT_REPORTERS:
        for fault_id in ("f1", *EFFECT_REPORTERS):     # a fault named like a process, or 'viz'
            assert senders(acl, f"robot/faults/effect/{process}/{fault_id}") == {process}, (process, fault_id)
        assert senders(acl, f"robot/faults/effect/{process}") == set()          # the key before faults had their own
        assert senders(acl, f"robot/faults/effect/{process}/f1/x") == set()
