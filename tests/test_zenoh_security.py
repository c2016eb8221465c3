"""The network surface: Zenoh config files (`gateway.zenoh.config_file`, `--zenoh-config`),
the tare switch (`gateway.zenoh.allow_tare`), and the examples in configs/zenoh/ run for real:
user-password authentication with access control, and mutual TLS, each against a
`proprio run` subprocess on a free loopback port.

Measured with zenoh 1.10 and asserted here: a peer without credentials, with a wrong
password, without a client certificate, with a certificate of another CA, or speaking
plain TCP to a TLS port gets no session (the handshake is refused; to the client it
looks like nobody listening: the open times out).  An authenticated user whom the access
control does not name gets a session and nothing on it: no sample, no reply, no token."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from conftest import LOAD_SENSITIVE, REPO, Proc, free_port, wait_for, write_usrpwd
from proprio.core.client import GatewayClient
from proprio.core.config import load_config
from proprio.core.errors import ConfigError
from proprio.core.zenoh_io import NotReachable, make_config

pytestmark = pytest.mark.slow  # every test here runs the daemon, a benchmark or a simulation: seconds to minutes each

KEY_PREFIX = "proprio/grips6"
START_TIMEOUT_S = 30.0
REFUSED_S = 2.0  # how long a refused client keeps trying before NotReachable
EXAMPLES = REPO / "configs" / "zenoh"
HAPTIC_PASSWORD = "CHANGE-ME-haptic"  # the placeholder in configs/zenoh/haptic-client.json5


# --------------------------------------------------------------------- config checks (no network)
BAD_FILES: list[tuple[str, str, str]] = [
    ("multicast scouting", "{ scouting: { multicast: { enabled: true } } }", "scouting/multicast/enabled"),
    ("multi-hop gossip", "{ scouting: { gossip: { multihop: true } } }", "scouting/gossip/multihop"),
    ("writable admin space", "{ adminspace: { enabled: true, permissions: { read: true, write: true } } }", "admin space"),
    ("plugins", "{ plugins_loading: { enabled: true } }", "plugins"),
    ("own listen endpoint", '{ listen: { endpoints: ["tcp/0.0.0.0:7447"] } }', "listen/endpoints"),
    ("own connect endpoint", '{ connect: { endpoints: ["tcp/10.0.0.1:7447"] } }', "connect/endpoints"),
    ("JSON5 syntax", "{ mode: 'peer', ", "zenoh cannot parse it"),
    ("unknown zenoh key", "{ multicast_please: true }", "unknown field"),
    (
        "ACL message name",
        '{ access_control: { enabled: true, rules: [{ id: "r", permission: "allow", flows: ["ingress"], messages: ["publish"], key_exprs: ["a"] }] } }',
        "unknown variant `publish`",
    ),
    (
        "ACL policy naming no rule",
        '{ access_control: { enabled: true, rules: [], subjects: [{ id: "s", usernames: ["u"] }], policies: [{ rules: ["nope"], subjects: ["s"] }] } }',
        "rule 'nope'",
    ),
    ("missing dictionary", '{ transport: { auth: { usrpwd: { user: "g", password: "p", dictionary_file: "absent.txt" } } } }', "does not exist"),
    ("usrpwd user without password", '{ transport: { auth: { usrpwd: { user: "g" } } } }', "user and password together"),
    ("missing certificate", '{ transport: { link: { tls: { root_ca_certificate: "absent.pem" } } } }', "does not exist"),
]


@pytest.mark.parametrize("name,text,msg", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_a_bad_zenoh_file_names_the_key(write_config: Callable[..., Path], tmp_path: Path, name: str, text: str, msg: str) -> None:
    f = tmp_path / "zenoh.json5"
    f.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_config(write_config({"gateway.zenoh.config_file": str(f)}))
    assert ei.value.key == "gateway.zenoh.config_file", str(ei.value)
    assert msg in ei.value.message, str(ei.value)


def test_paths_are_relative_to_their_file_and_own_endpoints_may_repeat_ours(write_config: Callable[..., Path], tmp_path: Path) -> None:
    """config_file is relative to the YAML; the dictionary relative to the Zenoh file; the file may
    repeat the YAML's endpoints, and the dictionary format is checked."""
    (tmp_path / "zenoh").mkdir()
    (tmp_path / "zenoh" / "users.txt").write_text("haptic:pw\n")
    (tmp_path / "zenoh" / "gw.json5").write_text(
        '{ listen: { endpoints: ["tcp/127.0.0.1:7447"] }, transport: { auth: { usrpwd: { user: "g", password: "p", dictionary_file: "users.txt" } } } }'
    )
    cfg = load_config(write_config({"gateway.zenoh.config_file": "zenoh/gw.json5", "gateway.zenoh.allow_tare": True}))
    assert cfg.gateway.zenoh.config_file == tmp_path / "zenoh" / "gw.json5"
    conf = make_config("peer", ["tcp/127.0.0.1:7447"], [], cfg.gateway.zenoh.config_file)
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) == str(tmp_path / "zenoh" / "users.txt")
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False and json.loads(conf.get_json("mode")) == "peer"
    (tmp_path / "zenoh" / "users.txt").write_text("# the gateway's users\nhaptic:pw\n")  # zenoh refuses comments
    with pytest.raises(ConfigError, match="expected 'user:password'"):
        load_config(write_config({"gateway.zenoh.config_file": "zenoh/gw.json5"}))


def _tls_file(tmp_path: Path, mtls: bool = True) -> Path:
    for n in ("ca.pem", "gw.pem", "gw.key"):
        (tmp_path / n).write_text("placeholder")  # the loader checks the files exist; zenoh reads them at open
    f = tmp_path / "tls.json5"
    f.write_text(
        '{ transport: { link: { tls: { root_ca_certificate: "ca.pem", listen_certificate: "gw.pem", listen_private_key: "gw.key", enable_mtls: %s } } } }'
        % str(mtls).lower()
    )
    return f


AUTH_CASES: list[tuple[str, str | None, list[str], bool]] = [
    ("no file", None, ["tcp/127.0.0.1:7447"], False),
    ("file without auth", "{ transport: { link: { tx: { lease: 10000 } } } }", ["tcp/127.0.0.1:7447"], False),
    ("usrpwd without dictionary", "usrpwd-no-dictionary", ["tcp/127.0.0.1:7447"], False),
    ("usrpwd", "usrpwd", ["tcp/127.0.0.1:7447"], True),
    ("TLS without mTLS", "tls-no-mtls", ["tls/127.0.0.1:7447"], False),
    ("mTLS on a tcp endpoint", "tls", ["tcp/127.0.0.1:7447"], False),
    ("mTLS on a tcp and a tls endpoint", "tls", ["tls/127.0.0.1:7447", "tcp/127.0.0.1:7448"], False),
    ("mTLS on tls endpoints", "tls", ["tls/127.0.0.1:7447"], True),
]


@pytest.mark.parametrize("name,kind,listen,ok", AUTH_CASES, ids=[c[0] for c in AUTH_CASES])
def test_allow_tare_needs_authentication(write_config: Callable[..., Path], tmp_path: Path, name: str, kind: str | None, listen: list[str], ok: bool) -> None:
    changes: dict[str, Any] = {"gateway.zenoh.allow_tare": True, "gateway.zenoh.listen": listen}
    if kind is not None:
        if kind.startswith("usrpwd"):
            f = write_usrpwd(tmp_path, {"haptic": "pw"}) if kind == "usrpwd" else tmp_path / "u.json5"
            if kind != "usrpwd":
                f.write_text('{ transport: { auth: { usrpwd: { user: "g", password: "p" } } } }')
        elif kind.startswith("tls"):
            f = _tls_file(tmp_path, mtls=kind == "tls")
        else:
            f = tmp_path / "z.json5"
            f.write_text(kind)
        changes["gateway.zenoh.config_file"] = str(f)
    path = write_config(changes)
    if ok:
        assert load_config(path).gateway.zenoh.allow_tare is True
        return
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    assert ei.value.key == "gateway.zenoh.allow_tare" and "needs authentication" in ei.value.message, str(ei.value)
    if "tcp and a tls" in name:
        assert "tcp/127.0.0.1:7448" in ei.value.message


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "proprio.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_cli_stops_with_exit_code_2_naming_the_key(write_config: Callable[..., Path], tmp_path: Path) -> None:
    port = free_port()
    # allow_tare without authentication: nothing starts
    r = _cli("run", "--config", str(write_config()), "--listen", f"tcp/127.0.0.1:{port}", "--set", "gateway.zenoh.allow_tare=true")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "'gateway.zenoh.allow_tare'" in lines[0], r.stdout + r.stderr
    assert "proprio:" not in r.stdout
    # a file that turns multicast scouting on: check-config and run both refuse it
    bad = tmp_path / "multicast.json5"
    bad.write_text("{ scouting: { multicast: { enabled: true } } }")
    for cmd in (
        ["check-config", str(write_config({"gateway.zenoh.config_file": str(bad)}))],
        ["run", "--listen", f"tcp/127.0.0.1:{port}", "--zenoh-config", str(bad)],
    ):
        r = _cli(*cmd)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1 and "'gateway.zenoh.config_file'" in lines[0] and "multicast" in lines[0], (cmd, r.stdout, r.stderr)
    # a tool's own file is checked the same way, naming its option
    r = _cli("watch", "--once", "--connect", f"tcp/127.0.0.1:{port}", "--zenoh-config", str(bad), "--timeout", "1")
    assert r.returncode == 2 and "'--zenoh-config'" in r.stderr, r.stdout + r.stderr
    # mTLS covers TLS endpoints only: a tcp endpoint added on the command line stops start-up (checked when the session opens)
    tls_cfg = write_config(
        {"gateway.zenoh.config_file": str(_tls_file(tmp_path)), "gateway.zenoh.allow_tare": True, "gateway.zenoh.listen": [f"tls/127.0.0.1:{port}"]}
    )
    r = _cli("run", "--config", str(tls_cfg), "--listen", f"tcp/127.0.0.1:{port}")
    assert r.returncode == 2 and "'gateway.zenoh.allow_tare'" in r.stderr and f"tcp/127.0.0.1:{port}" in r.stderr, r.stdout + r.stderr
    # `proprio estimate` declares tare itself in the split wiring: its own session must authenticate too
    secured = write_config({"gateway.zenoh.config_file": str(write_usrpwd(tmp_path, {"haptic": "pw"})), "gateway.zenoh.allow_tare": True})
    r = _cli("estimate", "--config", str(secured), "--connect", f"tcp/127.0.0.1:{port}")
    assert r.returncode == 2 and "'gateway.zenoh.allow_tare'" in r.stderr and "--zenoh-config" in r.stderr, r.stdout + r.stderr


def test_the_examples_load(tmp_path: Path) -> None:
    """configs/zenoh/*.json5 as shipped: zenoh parses them, and the daemon's two authenticate."""
    for f in EXAMPLES.glob("*.json5"):
        shutil.copy(f, tmp_path / f.name)
    (tmp_path / "users.txt").write_text(f"haptic:{HAPTIC_PASSWORD}\n")
    (tmp_path / "pki").mkdir()
    for n in ("ca.pem", "gateway.pem", "gateway.key", "haptic.pem", "haptic.key"):
        (tmp_path / "pki" / n).write_text("placeholder")
    names = sorted(f.name for f in EXAMPLES.glob("*.json5"))
    assert names == ["acl.json5", "haptic-client.json5", "tls-client.json5", "tls.json5"], names
    make_config("peer", ["tcp/127.0.0.1:7447"], [], tmp_path / "acl.json5", require_auth="gateway.zenoh.allow_tare")
    make_config("peer", ["tls/127.0.0.1:7447"], [], tmp_path / "tls.json5", require_auth="gateway.zenoh.allow_tare")
    make_config("client", [], ["tcp/127.0.0.1:7447"], tmp_path / "haptic-client.json5")
    make_config("client", [], ["tls/127.0.0.1:7447"], tmp_path / "tls-client.json5")


# --------------------------------------------------------------------- against a running daemon
def _session(endpoint: str, zenoh_config: Path | None) -> zenoh.Session:
    conf = make_config("client", [], [endpoint], zenoh_config)
    conf.insert_json5("connect/timeout_ms", "5000")
    return zenoh.open(conf)


def _refused(endpoint: str, zenoh_config: Path | None) -> bool:
    """A client is refused: its session never opens (bounded by REFUSED_S)."""
    try:
        GatewayClient([endpoint], KEY_PREFIX, connect_timeout_s=REFUSED_S, zenoh_config=zenoh_config).close()
    except NotReachable:
        return True
    return False


@LOAD_SENSITIVE
def test_acl_example_only_the_haptic_client_subscribes(spawn: Callable[..., Proc], write_config: Callable[..., Path], tmp_path: Path) -> None:
    """configs/zenoh/acl.json5 as shipped (beside a users.txt made here), with tare switched on
    to show that the access control still keeps it from the haptic client, and the command path
    on to show that only the haptic user's commands reach it."""
    shutil.copy(EXAMPLES / "acl.json5", tmp_path / "acl.json5")
    shutil.copy(EXAMPLES / "haptic-client.json5", tmp_path / "haptic-client.json5")
    (tmp_path / "users.txt").write_text(f"haptic:{HAPTIC_PASSWORD}\nother:other-secret\n")
    other = tmp_path / "other.json5"
    other.write_text('{ transport: { auth: { usrpwd: { user: "other", password: "other-secret" } } } }')
    wrong = tmp_path / "wrong.json5"
    wrong.write_text('{ transport: { auth: { usrpwd: { user: "haptic", password: "guessed" } } } }')
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = write_config({"gateway.zenoh.config_file": str(tmp_path / "acl.json5"), "gateway.zenoh.allow_tare": True, "gateway.command.enabled": True})
    gw = spawn("run", "--config", str(cfg), "--listen", endpoint)
    clients: list[GatewayClient] = []
    try:
        # (a) the haptic user: the wrench at rate, the status (published and queried), liveliness
        haptic = GatewayClient([endpoint], KEY_PREFIX, connect_timeout_s=START_TIMEOUT_S, zenoh_config=tmp_path / "haptic-client.json5")
        clients.append(haptic)
        wait_for(lambda: (w := haptic.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench for haptic", gw)
        st = wait_for(haptic.status, 5.0, "the status query")
        assert st["robot"] and st["estimator"]["tared"] is False
        wait_for(lambda: len(haptic.status_updates) > 0, 5.0, "a published status")
        assert wait_for(haptic.alive, 5.0, "the liveliness token")
        # ...and nothing else: not the config, not the tare (declared here, but the ACL denies the query)
        assert haptic.config(timeout_s=1.0) is None
        assert haptic.tare(timeout_s=1.0) is None
        # (b) an authenticated user the ACL does not name: a session, and nothing on it
        stranger = GatewayClient([endpoint], KEY_PREFIX, connect_timeout_s=10.0, zenoh_config=other)
        clients.append(stranger)
        assert stranger.session.info.peers_zid() or stranger.session.info.routers_zid(), "the stranger has no session"
        haptic.clear()
        wait_for(lambda: haptic.wrench_count() >= 1000, 10.0, "1000 more wrenches for haptic", gw)
        seqs = [w.seq for _, w in haptic.snapshot()[0]]
        # a loaded fresh-clone CI run lost 23 of 1025 (2.2 %) in this test's own subscriber;
        # what the ACL would cost is most of them (it denies by key, not by rate)
        assert len(seqs) >= 0.95 * (seqs[-1] - seqs[0] + 1), "the access control must not cost the haptic client samples"
        assert stranger.wrench_count() == 0 and not stranger.status_updates
        assert stranger.status(timeout_s=1.0) is None and stranger.config(timeout_s=1.0) is None
        assert stranger.tare(timeout_s=1.0) is None and not stranger.alive(1.0)
        # (c) no credentials, or a wrong password: no session at all
        assert _refused(endpoint, None), "a client without credentials got a session"
        assert _refused(endpoint, wrong), "a client with a wrong password got a session"
        # (d) the haptic user cannot write either: what it publishes on P/wrench reaches nobody
        inject = _session(endpoint, tmp_path / "haptic-client.json5")
        try:
            pub = inject.declare_publisher(f"{KEY_PREFIX}/wrench")
            for _ in range(200):
                pub.put(b"not a wrench")
                time.sleep(0.002)
            n0 = haptic.wrench_count()
            wait_for(lambda: haptic.wrench_count() > n0 + 200, 5.0, "wrenches after the injection attempt", gw)
        finally:
            inject.close()
        assert haptic.malformed == 0, "an injected sample reached the haptic client"
        st = wait_for(haptic.status, 5.0, "the status query")
        assert st["estimator"]["tared"] is False and st["estimator"]["tare_requests"] == 0
        # (e) P/command: the stranger's commands (malformed ones) are denied before the gateway sees
        # them; the haptic user's (of an unknown layout version) reach it and are counted as rejected
        for f, payload in ((other, b"\x01\x01"), (tmp_path / "haptic-client.json5", bytes([9]) + bytes(87))):
            sess = _session(endpoint, f)
            try:
                pub = sess.declare_publisher(f"{KEY_PREFIX}/command")
                if f == other:
                    for _ in range(100):
                        pub.put(payload)
                        time.sleep(0.002)
                else:
                    wait_for(
                        lambda: (pub.put(payload), (x := haptic.status(timeout_s=0.5)) is not None and x["command"]["rejected"]["version"] > 0)[1],
                        10.0,
                        "the haptic user's command counted",
                        gw,
                        poll_s=0.2,
                    )
            finally:
                sess.close()
        st = wait_for(haptic.status, 5.0, "the status query")
        assert st["command"]["rejected"]["malformed"] == 0 and st["command"]["accepted"] == 0, st["command"]
    finally:
        for c in clients:
            c.close()
    rc, _, out = gw.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0, out


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["/usr/bin/openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_pki(pki: Path) -> None:
    """A throwaway CA, the gateway's certificate (subjectAltName IP:127.0.0.1), the haptic
    client's, and a client certificate from another CA (``rogue``), as tls.json5 describes."""
    pki.mkdir(parents=True, exist_ok=True)
    for ca in ("ca", "rogue-ca"):
        _openssl(
            "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", f"/CN=proprio-{ca}", "-keyout", f"{ca}.key", "-out", f"{ca}.pem", cwd=pki
        )
    (pki / "san.ext").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    for name, ca in (("gateway", "ca"), ("haptic", "ca"), ("rogue", "rogue-ca")):
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={name}", "-keyout", f"{name}.key", "-out", f"{name}.csr", cwd=pki)
        _openssl(
            "x509",
            "-req",
            "-days",
            "2",
            "-in",
            f"{name}.csr",
            "-CA",
            f"{ca}.pem",
            "-CAkey",
            f"{ca}.key",
            "-CAcreateserial",
            "-extfile",
            "san.ext",
            "-out",
            f"{name}.pem",
            cwd=pki,
        )


def test_tls_example_mutual_tls_on_loopback(spawn: Callable[..., Proc], write_config: Callable[..., Path], tmp_path: Path) -> None:
    """configs/zenoh/tls.json5 and tls-client.json5 as shipped, with certificates made here:
    a client with the CA's certificate receives the wrench over tls/127.0.0.1:PORT; nobody else
    gets a session.  Authentication is not authorization: without an ACL every authenticated
    client may also publish, and (allow_tare being accepted with mTLS) tare."""
    if not Path("/usr/bin/openssl").exists():
        pytest.skip("no /usr/bin/openssl")
    for f in ("tls.json5", "tls-client.json5"):
        shutil.copy(EXAMPLES / f, tmp_path / f)
    make_pki(tmp_path / "pki")
    rogue = tmp_path / "rogue-client.json5"
    rogue.write_text((tmp_path / "tls-client.json5").read_text().replace("pki/haptic.", "pki/rogue."))
    no_cert = tmp_path / "no-cert-client.json5"
    no_cert.write_text('{ transport: { link: { tls: { root_ca_certificate: "pki/ca.pem" } } } }')
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    cfg = write_config({"gateway.zenoh.config_file": str(tmp_path / "tls.json5"), "gateway.zenoh.listen": [endpoint], "gateway.zenoh.allow_tare": True})
    gw = spawn("run", "--config", str(cfg))
    clients: list[GatewayClient] = []
    try:
        haptic = GatewayClient([endpoint], KEY_PREFIX, connect_timeout_s=START_TIMEOUT_S, zenoh_config=tmp_path / "tls-client.json5")
        clients.append(haptic)
        wait_for(lambda: (w := haptic.latest()) is not None and w.valid, START_TIMEOUT_S, "a valid wrench over TLS", gw)
        haptic.clear()
        wait_for(lambda: haptic.wrench_count() >= 500, 10.0, "500 wrenches over TLS", gw)
        assert haptic.malformed == 0
        assert _refused(endpoint, rogue), "a certificate of another CA got a session"
        assert _refused(endpoint, no_cert), "a TLS client without a certificate got a session"
        assert _refused(f"tcp/127.0.0.1:{port}", None), "plain TCP to the TLS port got a session"
        # measured: mTLS alone lets any certified client publish into P/wrench (hence acl.json5) and tare
        inject = _session(endpoint, tmp_path / "tls-client.json5")
        try:
            pub = inject.declare_publisher(f"{KEY_PREFIX}/wrench")
            deadline = time.monotonic() + 5.0
            while haptic.malformed == 0 and time.monotonic() < deadline:
                pub.put(b"not a wrench")
                time.sleep(0.01)
        finally:
            inject.close()
        assert haptic.malformed > 0, "without access control, an authenticated client's samples reach the others"
        reply = haptic.tare(timeout_s=10.0)
        assert reply is not None and reply["ok"] and reply["tared"], reply
    finally:
        for c in clients:
            c.close()
    rc, _, out = gw.stop(signal.SIGTERM, timeout_s=10.0)
    assert rc == 0, out


def test_the_split_wiring_off_this_machine_needs_authentication(write_config: Callable[..., Path], tmp_path: Path) -> None:
    """`proprio estimate` turns joint state from Zenoh into the wrench: on loopback it runs as
    before (the tests of the split wiring), on any other endpoint only with an authenticating
    session; the refusal comes before any session opens (192.0.2.1 is a documentation address)."""
    from proprio.core.zenoh_io import is_loopback

    assert all(is_loopback(e) for e in ("tcp/127.0.0.1:7447", "tls/localhost:7447", "tcp/[::1]:7447", "tcp/127.0.0.5:1#iface=lo"))
    assert not any(is_loopback(e) for e in ("tcp/192.0.2.1:7447", "tcp/0.0.0.0:7447", "tcp/[::]:7447", "tls/gateway.lab:7447"))
    r = _cli("estimate", "--config", str(write_config()), "--connect", "tcp/192.0.2.1:7447", timeout=30.0)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "'gateway.estimator_in_process'" in lines[0] and "192.0.2.1" in lines[0], r.stdout + r.stderr
    r = _cli("estimate", "--config", str(write_config()), "--listen", "tcp/0.0.0.0:0", timeout=30.0)
    assert r.returncode == 2 and "'gateway.estimator_in_process'" in r.stderr, r.stdout + r.stderr
