"""Opening a Zenoh session from an optional Zenoh JSON5 config file.

Without a file the session is a plain peer: multicast scouting finds other peers on the
LAN, no router is needed. With ``--zenoh-config FILE`` the file is Zenoh's own JSON5
configuration (endpoints, router, TLS, usrpwd authentication, access control) and is used
as is, except that ``mode`` defaults to ``peer`` when the file does not set it.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import zenoh

from puncture_rt.errors import ConfigError

_DEFAULT_SOURCE = "<zenoh defaults>"


def load_config(path: str | Path | None = None, *, overrides: dict[str, Any] | None = None) -> zenoh.Config:
    """Build a Zenoh config: the file's content (or defaults), peer mode unless set, then overrides.

    Parameters
    ----------
    path
        Zenoh JSON5 config file, or ``None`` for Zenoh's defaults.
    overrides
        ``{"dotted/key": value}`` inserted with ``Config.insert_json5`` after loading, e.g.
        ``{"connect/endpoints": ["tcp/127.0.0.1:7447"]}``. Keys use Zenoh's ``/`` separator.

    Raises
    ------
    ConfigError
        If the file is missing, unreadable or rejected by Zenoh, or an override is invalid;
        the message names the file.
    """
    source = str(path) if path is not None else _DEFAULT_SOURCE
    if path is None:
        config = zenoh.Config()
    else:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(source=source, field="", rule="Zenoh config file not found")
        try:
            config = zenoh.Config.from_file(str(p))
        except zenoh.ZError as exc:
            raise ConfigError(source=source, field="", rule=f"Zenoh rejected the config: {_one_line(exc)}") from exc
    if _get(config, "mode") is None:
        _insert(config, "mode", "peer", source)
    for key, value in (overrides or {}).items():
        _insert(config, key, value, source)
    return config


def open_session(
    path: str | Path | None = None, *, overrides: dict[str, Any] | None = None
) -> zenoh.Session:
    """Open a Zenoh session (peer by default) from an optional JSON5 config file.

    Parameters
    ----------
    path
        Zenoh JSON5 config file, or ``None``.
    overrides
        See :func:`load_config`.

    Raises
    ------
    ConfigError
        If the config is invalid or the session cannot open (e.g. ``connect`` endpoints
        unreachable with ``exit_on_failure``, or authentication refused).
    """
    config = load_config(path, overrides=overrides)
    return open_config(config, source=str(path) if path is not None else _DEFAULT_SOURCE)


def open_config(config: zenoh.Config, *, source: str = _DEFAULT_SOURCE) -> zenoh.Session:
    """Open a session from an already built config, mapping Zenoh errors to ConfigError."""
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise ConfigError(source=source, field="", rule=f"cannot open Zenoh session: {_one_line(exc)}") from exc
    _close_at_exit(session)
    return session


def _close_at_exit(session: zenoh.Session) -> None:
    # zenoh-python 1.10: a session left open with a Python-callback subscriber makes the
    # interpreter hang at exit (an ``atexit`` hook runs too late). threading's own exit hook
    # runs before thread joins and avoids it. Private CPython API, so guarded; callers
    # should still close their sessions.
    register = getattr(threading, "_register_atexit", None)
    if register is None:
        return

    def _close() -> None:
        if not session.is_closed():
            session.close()

    try:
        register(_close)
    except RuntimeError:
        pass  # interpreter already shutting down


def loopback_overrides(
    *, listen: list[int] | None = None, connect: list[int] | None = None, timeout_ms: int = 2000
) -> dict[str, Any]:
    """Overrides for an isolated loopback session (tests, benchmarks).

    Multicast scouting and gossip are off; endpoints are ``tcp/127.0.0.1:<port>``.

    Parameters
    ----------
    listen
        Ports to listen on (``[]``: none).
    connect
        Ports to connect to; the session fails to open if none can be reached in ``timeout_ms``.
    timeout_ms
        Connect timeout.
    """
    out: dict[str, Any] = {
        "mode": "peer",
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "listen/endpoints": [f"tcp/127.0.0.1:{p}" for p in (listen or [])],
    }
    if connect:
        out["connect/endpoints"] = [f"tcp/127.0.0.1:{p}" for p in connect]
        out["connect/timeout_ms"] = timeout_ms
        out["connect/exit_on_failure"] = True
    return out


def access_control_enabled(config: zenoh.Config) -> bool:
    """Whether the config turns Zenoh access control on."""
    return bool(_get(config, "access_control/enabled"))


def check_command_config(config: zenoh.Config, *, source: str | Path = _DEFAULT_SOURCE) -> None:
    """Refuse to accept remote commands on a session without authentication and access control.

    Raises
    ------
    ConfigError
        If ``access_control.enabled`` is not true or no usrpwd ``dictionary_file`` is set.
    """
    if not access_control_enabled(config):
        raise ConfigError(
            source=source, field="access_control.enabled",
            rule="telemetry.commands_enabled needs Zenoh access control (see configs/zenoh-acl-example.json5)",
        )
    if not _get(config, "transport/auth/usrpwd/dictionary_file"):
        raise ConfigError(
            source=source, field="transport.auth.usrpwd.dictionary_file",
            rule="telemetry.commands_enabled needs usrpwd authentication to identify the operator",
        )


def _get(config: zenoh.Config, key: str) -> Any:
    try:
        raw = config.get_json(key)
    except zenoh.ZError:
        return None
    if isinstance(raw, str):
        try:
            return json.loads(raw)
        except ValueError:
            return raw
    return raw


def _insert(config: zenoh.Config, key: str, value: Any, source: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise ConfigError(source=source, field=key.replace("/", "."), rule=_one_line(exc)) from exc


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    # Zenoh appends "at /root/.cargo/.../file.rs:NN." source locations; drop them.
    cut = text.find(" at /")
    return text[:cut] if cut > 0 else text
