"""Authenticated links: a per-run secret (Zenoh user/password) and access control by role.

``teleop up`` makes a fresh secret for every run (:func:`create_run_auth`) in
``<run folder>/auth/`` (directory 0700, files 0600) and gives all three programs
``--auth DIR``; by hand, ``teleop auth DIR`` makes the same directory and the three
programs take the same ``--auth DIR``. Each program then (:func:`apply_auth`):

- presents its own user name and password (``transport/auth/usrpwd``) when it connects:
  a peer without them, or with a wrong password, is refused at the handshake and gets
  nothing in;
- the **relay** checks connecting peers against ``relay.dict`` (the master's and the
  slave's entries) and enforces **access control** (``access_control``, default deny):
  the user ``master`` may publish only on ``{prefix}/m2s/tx`` and subscribe only to
  ``{prefix}/s2m/rx``, the user ``slave`` the mirror image, and the relay itself publishes
  only the ``.../rx`` keys to them. Holding the slave's credentials does not let a peer
  publish on the master's keys;
- the **master** and the **slave** check anyone connecting to their own listen endpoint
  against ``peer.dict``, which holds only the relay's entry;
- the optional **clock-sync** link (``--clock-sync``: the master queries the slave's
  clock directly, not through the relay; :func:`apply_sync_auth`): the slave's server
  accepts only the master's credentials (``sync.dict``), so no other process can answer
  or skew the offset the delay measurement rests on.

Files: ``<role>.json`` (``{"user", "password"}``), ``relay.dict``, ``peer.dict`` and
``sync.dict`` (Zenoh's ``dictionary_file`` format, one ``user:password`` per line). For hosts on
untrusted networks use TLS or mTLS as well: example configs in
``common/net/zenoh_configs/`` (pass one with ``--config``).
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

from common.errors import TeleopError

ROLES = ("relay", "master", "slave")
AUTH_DIR_NAME = "auth"


class AuthError(TeleopError):
    """An auth directory is missing, unreadable or incomplete (the message names it)."""


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` readable by the owner only (0600 from creation on)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


def create_run_auth(directory: Path) -> Path:
    """A fresh secret for one run: user/password per role, the relay's and the peers'
    dictionaries, all 0600 in ``directory`` (0700). Returns the directory."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    creds = {role: {"user": role, "password": secrets.token_urlsafe(24)} for role in ROLES}
    for role, c in creds.items():
        _write_private(directory / f"{role}.json", json.dumps(c) + "\n")
    _write_private(directory / "relay.dict", "".join(
        f"{c['user']}:{c['password']}\n" for role, c in creds.items() if role != "relay"))
    relay, master = creds["relay"], creds["master"]
    _write_private(directory / "peer.dict", f"{relay['user']}:{relay['password']}\n")
    _write_private(directory / "sync.dict", f"{master['user']}:{master['password']}\n")
    return directory


def load_credentials(directory: Path, role: str) -> dict[str, str]:
    """``{"user", "password"}`` of ``role`` from an auth directory (AuthError naming the
    file otherwise)."""
    path = Path(directory) / f"{role}.json"
    try:
        c = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise AuthError(f"auth file {path} is missing or unreadable ({exc}); make the "
                        "directory with `teleop auth DIR`") from None
    if not isinstance(c, dict) or not all(isinstance(c.get(k), str) and c[k]
                                          for k in ("user", "password")):
        raise AuthError(f"auth file {path} must hold {{\"user\": ..., \"password\": ...}}")
    return c


def relay_acl(prefix: str = "teleop") -> dict[str, Any]:
    """The relay's ``access_control`` table: default deny, each side on its own keys."""
    def rules(role: str, tx: str, rx: str) -> list[dict[str, Any]]:
        def rule(what: str, message: str, flow: str, key: str) -> dict[str, Any]:
            return {"id": f"{role}_{what}", "messages": [message], "flows": [flow],
                    "permission": "allow", "key_exprs": [f"{prefix}/{key}"]}

        return [rule("publishes", "put", "ingress", f"{tx}/tx"),
                rule("learns_relay_subscribes", "declare_subscriber", "egress", f"{tx}/tx"),
                rule("subscribes", "declare_subscriber", "ingress", f"{rx}/rx"),
                rule("receives", "put", "egress", f"{rx}/rx")]

    m, s = rules("master", "m2s", "s2m"), rules("slave", "s2m", "m2s")
    return {
        "enabled": True, "default_permission": "deny", "rules": m + s,
        "subjects": [{"id": "master", "usernames": ["master"]},
                     {"id": "slave", "usernames": ["slave"]}],
        "policies": [{"rules": [r["id"] for r in m], "subjects": ["master"]},
                     {"rules": [r["id"] for r in s], "subjects": ["slave"]}],
    }


def apply_auth(cfg: Any, directory: Path | str, role: str, prefix: str = "teleop") -> None:
    """Insert ``role``'s credentials, its dictionary of accepted peers and (relay) the
    access control into a Zenoh config (see the module doc)."""
    directory = Path(directory)
    _insert_usrpwd(cfg, directory, role, "relay.dict" if role == "relay" else "peer.dict")
    if role == "relay":
        cfg.insert_json5("access_control", json.dumps(relay_acl(prefix)))


def apply_sync_auth(cfg: Any, directory: Path | str, role: str) -> None:
    """Credentials for the clock-sync session of ``role`` (master or slave): the slave's
    server accepts the master alone (``sync.dict``)."""
    _insert_usrpwd(cfg, Path(directory), role, "sync.dict")


def _insert_usrpwd(cfg: Any, directory: Path, role: str, dictionary: str) -> None:
    c = load_credentials(directory, role)
    dict_file = directory / dictionary
    if not dict_file.is_file():
        raise AuthError(f"auth file {dict_file} is missing; make the directory with "
                        "`teleop auth DIR`")
    cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(c["user"]))
    cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(c["password"]))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dict_file)))
