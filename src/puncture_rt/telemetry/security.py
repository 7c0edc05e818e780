"""``puncture-rt security init DIR``: a throw-away TLS + authentication + access-control setup.

For trying remote commands on one machine, not for production: it makes a certificate
authority, a rig (server) certificate for ``127.0.0.1``/``localhost``, one client
certificate per user (mutual TLS), a users file with random passwords, and Zenoh configs:
``rig.json5`` (the service: TLS listen, usrpwd, the access control of
:func:`access_control`), ``operator.json5`` and ``viewer.json5`` (clients). The operator
may put on ``puncture/*/cmd/**``; the viewer may only watch, so its commands are dropped
by the rig's access control. Certificates are made with the ``openssl`` command.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from puncture_rt.core.errors import ConfigError, HardwareError

#: Users made by :func:`init_security`; only the first may send commands.
USERS: tuple[str, ...] = ("operator", "viewer")
#: Validity of the throw-away certificates, days.
CERT_DAYS = 30


@dataclass(frozen=True)
class SecuritySetup:
    """What :func:`init_security` wrote.

    Attributes
    ----------
    directory
        The new directory.
    endpoint
        Where the rig listens, e.g. ``tls/127.0.0.1:7447``.
    rig_config
        Zenoh config of the service (``run --zenoh-config``).
    client_configs
        User name → that user's client config.
    files
        Every file written.
    """

    directory: Path
    endpoint: str
    rig_config: Path
    client_configs: dict[str, Path]
    files: tuple[Path, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"directory": str(self.directory), "endpoint": self.endpoint, "rig_config": str(self.rig_config),
                "client_configs": {k: str(v) for k, v in self.client_configs.items()},
                "files": [str(f) for f in self.files]}


def access_control() -> dict[str, Any]:
    """The rig's Zenoh ``access_control`` section: telemetry for every authenticated session,
    ``cmd/**`` puts for ``operator`` only, everything else denied.

    ``configs/zenoh-acl-example.json5`` carries the same section (a test compares them).
    """
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "telemetry", "messages": ["put", "declare_subscriber", "query", "reply", "declare_queryable"],
             "flows": ["egress", "ingress"], "permission": "allow",
             "key_exprs": ["puncture/*/samples", "puncture/*/status", "puncture/*/events", "puncture/*/info"]},
            {"id": "telemetry-history",
             "messages": ["put", "declare_subscriber", "query", "reply", "declare_queryable",
                          "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
             "flows": ["egress", "ingress"], "permission": "allow",
             "key_exprs": ["puncture/*/samples/@adv/**", "puncture/*/status/@adv/**", "puncture/*/events/@adv/**",
                           "puncture/*/alive"]},
            {"id": "cmd-declare", "messages": ["declare_subscriber"], "flows": ["egress", "ingress"],
             "permission": "allow", "key_exprs": ["puncture/*/cmd/**"]},
            {"id": "cmd-put", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
             "key_exprs": ["puncture/*/cmd/**"]},
        ],
        "subjects": [{"id": "everyone"}, {"id": "operator", "usernames": ["operator"]}],
        "policies": [
            {"id": "telemetry-for-all", "rules": ["telemetry", "telemetry-history", "cmd-declare"],
             "subjects": ["everyone"]},
            {"id": "commands-for-operator", "rules": ["cmd-put"], "subjects": ["operator"]},
        ],
    }


def init_security(directory: Path, *, port: int = 7447, host: str = "127.0.0.1") -> SecuritySetup:
    """Write a throw-away CA, certificates, users file, ACL and Zenoh configs into a new ``directory``.

    Parameters
    ----------
    directory
        Must not exist, or be empty (nothing is ever overwritten).
    port
        TCP port the rig listens on.
    host
        Address the rig listens on and the clients connect to (in the rig certificate).

    Raises
    ------
    ConfigError
        ``directory`` holds files already.
    HardwareError
        The ``openssl`` command is missing or fails.
    """
    if directory.exists() and (not directory.is_dir() or any(directory.iterdir())):
        raise ConfigError(source=str(directory), field="", rule="exists and is not empty; give a new directory "
                          "(security init never overwrites keys)")
    openssl = shutil.which("openssl")
    if openssl is None:
        raise HardwareError(backend="openssl", reason="the openssl command is needed to make the certificates")
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    d = directory.resolve()
    written: list[Path] = []

    def ssl(*args: str) -> None:
        try:
            subprocess.run([openssl, *args], cwd=d, check=True, capture_output=True, text=True)
        except subprocess.CalledProcessError as exc:
            raise HardwareError(backend="openssl", reason=" ".join(exc.stderr.split())[:300]) from None

    ssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
        "-days", str(CERT_DAYS), "-subj", "/CN=puncture-rt throw-away CA")
    written += [d / "ca.key", d / "ca.pem"]
    _leaf(ssl, d, "rig", f"subjectAltName=DNS:localhost,IP:{host}")
    written += [d / "rig.key", d / "rig.pem"]
    for user in USERS:
        _leaf(ssl, d, user, None)
        written += [d / f"{user}.key", d / f"{user}.pem"]
    for srl in d.glob("*.srl"):
        srl.unlink()
    passwords = {u: secrets.token_urlsafe(18) for u in USERS}
    users = d / "users.txt"
    _write(users, "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    written.append(users)
    endpoint = f"tls/{host}:{port}"
    rig_cfg = d / "rig.json5"
    _write(rig_cfg, json.dumps(_rig_config(d, endpoint, users), indent=2))
    written.append(rig_cfg)
    clients = {}
    for user in USERS:
        path = d / f"{user}.json5"
        _write(path, json.dumps(_client_config(d, endpoint, user, passwords[user]), indent=2))
        clients[user] = path
        written.append(path)
    for f in written:
        if f.suffix in (".key", ".txt", ".json5"):
            os.chmod(f, 0o600)  # private keys and passwords: this user only
    return SecuritySetup(directory=d, endpoint=endpoint, rig_config=rig_cfg, client_configs=clients,
                         files=tuple(written))


def _leaf(ssl: Any, d: Path, name: str, san: str | None) -> None:
    ssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
        "-subj", f"/CN={name}")
    ext = d / f"{name}.ext"
    ext.write_text((san + "\n") if san else "basicConstraints=CA:FALSE\n")
    ssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
        "-out", f"{name}.pem", "-days", str(CERT_DAYS), "-extfile", ext.name)
    (d / f"{name}.csr").unlink()
    ext.unlink()


def _write(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def _scouting_off() -> dict[str, Any]:
    return {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def _rig_config(d: Path, endpoint: str, users: Path) -> dict[str, Any]:
    return {
        "mode": "peer",
        "listen": {"endpoints": [endpoint]},
        "scouting": _scouting_off(),
        "transport": {
            "link": {"tls": {"listen_private_key": str(d / "rig.key"), "listen_certificate": str(d / "rig.pem"),
                             "root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True}},
            "auth": {"usrpwd": {"dictionary_file": str(users)}},
        },
        "access_control": access_control(),
    }


def _client_config(d: Path, endpoint: str, user: str, password: str) -> dict[str, Any]:
    return {
        "mode": "peer",
        "connect": {"endpoints": [endpoint]},
        "listen": {"endpoints": []},
        "scouting": _scouting_off(),
        "transport": {
            "link": {"tls": {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True,
                             "connect_private_key": str(d / f"{user}.key"),
                             "connect_certificate": str(d / f"{user}.pem")}},
            "auth": {"usrpwd": {"user": user, "password": password}},
        },
    }
