"""Authenticated links across two network namespaces (a veth pair made and removed here).

The relay and the slave's real link (``PeerLink`` with ``--auth``) run in namespace A;
peers in namespace B try to get messages to the slave: without credentials, with a wrong
password, with the slave's credentials on the master's key or the relay's key, and straight
to the slave's own listener. Only the master's genuine messages arrive. The same set-up
without ``--auth`` lets the stranger in (so the check can fail).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from common.net.auth import create_run_auth

ROOT = Path(__file__).resolve().parent.parent
HELPER = str(ROOT / "tests" / "auth_peer.py")
COUNT = 100


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture
def namespaces():
    """Two namespaces joined by a veth pair: A 10.213.N.1, B 10.213.N.2."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 (ip netns) to make two network namespaces")
    tag = os.getpid() % 100_000
    a, b = f"tlA{tag}", f"tlB{tag}"
    net = f"10.213.{tag % 250}"
    try:
        _ip("netns", "add", a)
        _ip("netns", "add", b)
        _ip("link", "add", f"vA{tag}", "type", "veth", "peer", "name", f"vB{tag}")
        _ip("link", "set", f"vA{tag}", "netns", a)
        _ip("link", "set", f"vB{tag}", "netns", b)
        for ns, dev, addr in ((a, f"vA{tag}", f"{net}.1"), (b, f"vB{tag}", f"{net}.2")):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
    except (subprocess.CalledProcessError, OSError) as exc:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot make network namespaces here: {exc}")
    yield a, b, net
    for ns in (a, b):  # deleting a namespace removes its end of the veth pair, and the pair
        subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _in(ns: str, *cmd: str, stdin: int | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *cmd], env=_env(),
                            stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _run(namespaces, tmp_path: Path, secure: bool) -> dict[str, int]:
    a, b, net = namespaces
    auth = create_run_auth(tmp_path / "auth")
    wrong = tmp_path / "wrong"
    shutil.copytree(auth, wrong)
    (wrong / "master.json").write_text(json.dumps({"user": "master", "password": "guess"}))
    relay_ep, slave_ep = f"tcp/{net}.1:7447", f"tcp/{net}.1:7450"
    flags = ["--auth", str(auth)] if secure else ["--insecure"]
    procs = []
    try:
        relay = _in(a, "-m", "netem", "--listen", relay_ep, "--delay-ms", "0",
                    "--duration", "40", *flags)
        procs.append(relay)
        assert relay.stdout is not None
        assert relay.stdout.readline().startswith("relay: listening"), relay.stderr.read()
        # the receiver drains until told that every peer is done (plus a grace), 60 s at most
        rx = _in(a, HELPER, "receive", str(auth), relay_ep, slave_ep, "60",
                 stdin=subprocess.PIPE) if secure else \
            _in(a, "-c", _INSECURE_RECEIVER, relay_ep, slave_ep, "60", stdin=subprocess.PIPE)
        procs.append(rx)
        assert rx.stdout is not None and rx.stdout.readline().strip() == "ready"
        m2s_tx, m2s_rx = "teleop/m2s/tx", "teleop/m2s/rx"
        attempts = [  # (tag, endpoint, key, credentials dir, role)
            (1, relay_ep, m2s_tx, str(auth), "master"),  # the genuine master
            (2, relay_ep, m2s_tx, None, None),  # a stranger
            (3, relay_ep, m2s_tx, str(wrong), "master"),  # a wrong password
            (4, relay_ep, m2s_tx, str(auth), "slave"),  # the slave on the master's key
            (5, relay_ep, m2s_rx, str(auth), "slave"),  # the slave on the relay's key
            (6, slave_ep, m2s_rx, str(auth), "master"),  # the master, bypassing the relay
            (7, slave_ep, m2s_rx, None, None),  # a stranger at the slave's listener
        ]
        pubs = []
        for tag, ep, key, cred, role in attempts:
            args = [HELPER, "publish", ep, key, str(tag), str(COUNT)]
            if secure and cred:
                args += [cred, role]
            pubs.append(_in(b, *args))
        procs += pubs
        for p in pubs:
            p.communicate(timeout=60)
        out, err = rx.communicate("done\n", timeout=60)
        return json.loads(out.strip().splitlines()[-1])["tags"]
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.communicate(timeout=20)


_INSECURE_RECEIVER = """
import json, sys, time
from collections import Counter
sys.path.insert(0, @TESTS@)
from auth_peer import end_on_stdin
from common.net.peer_link import PeerLink
from common.net.wire import decode
link = PeerLink("slave", connect=sys.argv[1], listen=sys.argv[2])
print("ready", flush=True)
tags, end = Counter(), end_on_stdin(float(sys.argv[3]))
while time.monotonic() < end[0]:
    for data, _ in link.drain():
        tags[str(int(decode(data).q_d[0]))] += 1
    time.sleep(0.01)
link.close()
print(json.dumps({"tags": tags}), flush=True)
""".replace("@TESTS@", repr(str(ROOT / "tests")))


def test_only_the_credentialed_master_reaches_the_slave(namespaces, tmp_path: Path) -> None:
    tags = _run(namespaces, tmp_path, secure=True)
    assert tags == {"1": COUNT}, tags


def test_without_auth_a_stranger_gets_in(namespaces, tmp_path: Path) -> None:
    tags = _run(namespaces, tmp_path, secure=False)
    assert tags.get("1") == COUNT and tags.get("2") == COUNT, tags
    assert tags.get("7") == COUNT, tags  # straight to the slave's listener too
