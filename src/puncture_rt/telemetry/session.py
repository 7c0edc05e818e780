"""Opening Zenoh sessions: local-only by default, a network only when a config file says so.

Two roles:

* the **service** (``run``, ``replay publish``: whoever publishes as a rig) opens with
  :func:`open_service`. By default it listens on loopback only, on the fixed endpoint
  ``tcp/127.0.0.1:7447`` (:data:`LOCAL_PORTS`), with multicast scouting and gossip off:
  nothing on the LAN can discover it, read its telemetry or spoof its keys. When 7447 is
  taken (a second service on the same host, or a ``zenohd`` router), it takes the next free
  port of :data:`LOCAL_PORTS` (7448, 7449, 7450); when all four are taken the service's
  telemetry cannot open (the run says "telemetry off" and goes on recording).
* a **client** (``monitor``, ``cmd``, ``rigs``, ``echo``, ``hz``, ``foxglove``) opens with
  :func:`open_session`. By default it connects only to the local services that the rig
  registry (:mod:`~puncture_rt.telemetry.registry`) lists *and* that really hold their
  port, waiting for one to appear if none runs yet, so a process squatting on a free port
  of :data:`LOCAL_PORTS` is never connected to (several services at once are all seen;
  pick one with ``--rig``). Every client retries a lost connection every
  :data:`CONNECT_RETRY_MAX_MS` ms at most. A plain Zenoh program finds the service with that one endpoint, e.g.
  ``z_sub -e tcp/127.0.0.1:7447 -k 'puncture/**'``; without it a default Zenoh peer looks
  for peers by multicast, which the service does not answer.

``--zenoh-config FILE`` is Zenoh's own JSON5 configuration (endpoints, router, TLS, usrpwd
authentication, access control) and is how a service is opened to a network: the file
must set ``listen.endpoints`` itself (e.g. ``tls/0.0.0.0:7447``). Whatever the file leaves at
Zenoh's defaults keeps the local-only default above: unset ``listen.endpoints`` stays on
loopback, unset multicast scouting and gossip stay off, ``mode`` is ``peer``.
``configs/zenoh-network-example.json5`` is a network service with TLS, authentication
and access control; the README's security section walks through it.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from puncture_rt.core.errors import ConfigError

_DEFAULT_SOURCE = "<zenoh defaults>"
#: Loopback ports a service listens on (the first free one) and clients connect to (all).
LOCAL_PORTS: tuple[int, ...] = (7447, 7448, 7449, 7450)
_LOCAL_HOST = "127.0.0.1"
#: Longest wait between a client's connection attempts, ms (Zenoh's default backs off to 4 s,
#: which made a viewer started before the rig begin seconds late).
CONNECT_RETRY_MAX_MS = 200
_CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": CONNECT_RETRY_MAX_MS, "period_increase_factor": 2}
#: How often a client waiting for a local rig looks at the registry, s.
_REGISTRY_POLL_S = 0.1


def local_endpoints() -> list[str]:
    """``tcp/127.0.0.1:<port>`` for every port of :data:`LOCAL_PORTS`."""
    return [f"tcp/{_LOCAL_HOST}:{p}" for p in LOCAL_PORTS]


def load_config(path: str | Path | None = None, *, overrides: dict[str, Any] | None = None,
                role: str = "client") -> zenoh.Config:
    """Build a Zenoh config: the file's content (or defaults), the local-only defaults, then overrides.

    Parameters
    ----------
    path
        Zenoh JSON5 config file, or ``None`` for Zenoh's defaults.
    overrides
        ``{"dotted/key": value}`` inserted with ``Config.insert_json5`` after loading, e.g.
        ``{"connect/endpoints": ["tcp/127.0.0.1:7447"]}``. Keys use Zenoh's ``/`` separator.
    role
        ``"client"``: an unset ``connect.endpoints`` becomes :func:`local_endpoints` and an
        unset ``listen.endpoints`` becomes none. ``"service"``: an unset ``listen.endpoints``
        is left for :func:`open_service` to fill with the first free local port. Both:
        ``mode`` peer and multicast scouting and gossip off unless set.

    Raises
    ------
    ConfigError
        If the file is missing, unreadable or rejected by Zenoh, or an override is invalid;
        the message names the file.
    """
    if role not in ("client", "service"):
        raise ValueError(f"role must be 'client' or 'service', not {role!r}")
    source = str(path) if path is not None else _DEFAULT_SOURCE
    if path is None:
        config = zenoh.Config()
    else:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(source=source, field="", rule="Zenoh config file not found")
        try:
            config = zenoh.Config.from_file(str(p))
        except (zenoh.ZError, OSError, ValueError) as exc:
            raise ConfigError(source=source, field="", rule=f"Zenoh rejected the config: {_one_line(exc)}") from exc
    for key, value in (overrides or {}).items():
        _insert(config, key, value, source)
    defaults = zenoh.Config()
    if _get(config, "mode") is None:
        _insert(config, "mode", "peer", source)
    for key in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        if _get(config, key) is None:
            _insert(config, key, False, source)
    if _get(config, "connect/retry") is None:
        _insert(config, "connect/retry", _CONNECT_RETRY, source)
    if role == "client":
        if _get(config, "connect/endpoints") == _get(defaults, "connect/endpoints"):
            _insert(config, "connect/endpoints", local_endpoints(), source)
        if _get(config, "listen/endpoints") == _get(defaults, "listen/endpoints"):
            _insert(config, "listen/endpoints", [], source)
    return config


def listens_by_default(config: zenoh.Config) -> bool:
    """Whether ``listen.endpoints`` is still Zenoh's default (the service then takes a local port)."""
    return bool(_get(config, "listen/endpoints") == _get(zenoh.Config(), "listen/endpoints"))


def open_service(
    path: str | Path | None = None, *, overrides: dict[str, Any] | None = None
) -> tuple[zenoh.Session, list[str]]:
    """Open the session of a service (a rig's publisher): local-only unless the file says otherwise.

    Parameters
    ----------
    path, overrides
        See :func:`load_config`.

    Returns
    -------
    session, endpoints
        The open session and the endpoints it listens on (for the run's report).

    Raises
    ------
    ConfigError
        The config is invalid, or every port of :data:`LOCAL_PORTS` is taken, or Zenoh
        cannot open the session.
    """
    source = str(path) if path is not None else _DEFAULT_SOURCE
    config = load_config(path, overrides=overrides, role="service")
    if not listens_by_default(config):
        listen = _get(config, "listen/endpoints")
        return open_config(config, source=source), list(listen) if isinstance(listen, list) else [str(listen)]
    errors: list[str] = []
    for endpoint in local_endpoints():
        _insert(config, "listen/endpoints", [endpoint], source)
        try:
            return open_config(config, source=source), [endpoint]
        except ConfigError as exc:
            errors.append(f"{endpoint}: {exc.rule}")
    ports = f"{LOCAL_PORTS[0]}-{LOCAL_PORTS[-1]}"
    raise ConfigError(source=source, field="listen.endpoints",
                      rule=f"every local port {ports} is taken (other services running?); last: {errors[-1]}")


def open_session(
    path: str | Path | None = None, *, overrides: dict[str, Any] | None = None, rig: str | None = None,
    wait_s: float | None = 0.0, on_wait: Callable[[], None] | None = None,
) -> zenoh.Session:
    """Open a client session (``monitor``, ``cmd``, ``foxglove``, ...): by default it reaches the local services.

    Parameters
    ----------
    path
        Zenoh JSON5 config file, or ``None``.
    overrides
        See :func:`load_config`.
    rig
        Only with neither ``path`` nor ``overrides`` (the local default): connect to this
        rig's registered endpoints (``None``: every verified local rig).
    wait_s
        Local default only: wait up to this long, s, for a verified rig to appear
        (``None``: without end; ``0``: do not wait). With none found the session opens
        with no endpoint: it sees no rig (commands say "no rig listening").
    on_wait
        Called once if the client has to wait (e.g. to print "waiting for rig ...").

    Raises
    ------
    ConfigError
        If the config is invalid or the session cannot open (e.g. ``connect`` endpoints
        unreachable with ``exit_on_failure``, or authentication refused).
    """
    source = str(path) if path is not None else _DEFAULT_SOURCE
    config = load_config(path, overrides=overrides)
    if path is None and overrides is None:
        # only the verified rigs, never every port of LOCAL_PORTS: a squatter there is not a rig
        _insert(config, "connect/endpoints", wait_for_local_rigs(rig, wait_s=wait_s, on_wait=on_wait), source)
    return open_config(config, source=source)


def wait_for_local_rigs(rig: str | None = None, *, wait_s: float | None = 0.0,
                        on_wait: Callable[[], None] | None = None) -> list[str]:
    """Endpoints of the verified local rigs (:func:`~puncture_rt.telemetry.registry.verified`), waiting for one.

    Parameters
    ----------
    rig
        Rig name, or ``None`` for every rig.
    wait_s
        Longest wait, s (``None``: without end).
    on_wait
        Called once when the first look finds nothing and the wait begins.
    """
    from puncture_rt.telemetry.registry import verified

    deadline = None if wait_s is None else time.monotonic() + wait_s
    told = False
    while True:
        found = verified(rig)
        if found:
            return sorted({ep for e in found for ep in e.endpoints})
        if deadline is not None and time.monotonic() >= deadline:
            return []
        if not told and on_wait is not None:
            on_wait()
            told = True
        time.sleep(_REGISTRY_POLL_S)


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
    """Overrides for an isolated loopback session on chosen ports (tests, benchmarks).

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
        If ``access_control.enabled`` is not true, its ``default_permission`` is ``allow``
        (every message no rule names would pass, ``cmd/**`` puts included), or no usrpwd
        ``dictionary_file`` is set.
    """
    if not access_control_enabled(config):
        raise ConfigError(
            source=source, field="access_control.enabled",
            rule="telemetry.commands_enabled needs Zenoh access control (see configs/zenoh-acl-example.json5)",
        )
    if str(_get(config, "access_control/default_permission")).lower() != "deny":
        raise ConfigError(
            source=source, field="access_control.default_permission",
            rule="must be \"deny\" when telemetry.commands_enabled (with \"allow\" anyone may put on cmd/**)",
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
