"""The controller registry: every control law by name, with its parameter model and recorded signals.

A law is one module. It defines its parameter model (a :class:`~puncture_rt.config._base.Model`,
``extra="forbid"``; or none, when it reads the shared ``[gains]`` table), its controller
class (its state layout and step kernel, :mod:`puncture_rt.blocks.controllers.base`) and
one :class:`Law` naming them, which it hands to :func:`register` when imported.

Everything that lists controllers reads this registry: the run file's ``controller`` and
its per-law tables ``[controllers.<name>]``, the CLI's ``--controller`` choices, ``config
schema``, the tuning space, the telemetry schemas, the reproduction and the meaning of the
recorded signals.

Where the laws come from (the registry is on the config floor, so that the run file can be
checked against it; it finds the laws by name, as a plugin host does, so no import from this
floor reaches up):

* the package's own laws: the modules in :data:`BUILTIN_MODULES`, imported by name;
* installed plugins: the entry points of group :data:`ENTRY_POINT_GROUP`
  (``puncture_rt.controllers``), each naming a :class:`Law` (``my_law.law:LAW``) or a
  module that registers its laws when imported;
* in-process: :func:`register` (tests, notebooks).

The recorded signals: every law fills the five slots ``s, sigma, k_hat, h_hat, xi`` of the
sample record (:mod:`puncture_rt.core.sample`, unchanged); :attr:`Law.signals` says what
each means for that law, with its unit. A slot a law does not use is recorded as 0.
"""

from __future__ import annotations

import importlib
import sys
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from types import MappingProxyType
from typing import Any

from puncture_rt.config._base import Model
from puncture_rt.core.errors import PunctureError

#: the entry-point group a plugin law registers under
ENTRY_POINT_GROUP = "puncture_rt.controllers"
#: the package's own law modules, imported by name on the first look-up
BUILTIN_MODULES: tuple[str, ...] = ("puncture_rt.blocks.controllers.laws", "puncture_rt.blocks.controllers.pid")
#: the recorded slots of the sample record a law's optional signals map onto
SIGNAL_SLOTS: tuple[str, ...] = ("s", "sigma", "k_hat", "h_hat", "xi")


class LawError(PunctureError, ValueError):
    """A law cannot be registered or found (a plugin's mistake, or an unknown name)."""

    def __init__(self, name: str, rule: str) -> None:
        self.name = name
        self.rule = rule
        super().__init__(rule if repr(name) in rule else f"controller {name!r}: {rule}")


@dataclass(frozen=True, slots=True)
class Law:
    """One control law, as the registry knows it.

    Attributes
    ----------
    name
        Its name in run files and on the command line (lowercase, ``[a-z0-9_]``).
    summary
        One line for ``--help``, ``config schema`` and the telemetry schema.
    controller
        Builds the controller: ``controller(gains, impedance, params)`` →
        :class:`~puncture_rt.blocks.controllers.base.Controller` (its class).
    params
        Its parameter model, read from ``[controllers.<name>]``; None: the law reads
        only the shared ``[gains]`` (the paper's laws).
    signals
        Recorded slot (:data:`SIGNAL_SLOTS`) → what it holds for this law, with its unit.
    tuning
        Run-file keys ``puncture-rt tune`` searches for this law, in the order it searches them.
    reproduction
        The reproduction (``puncture-rt reproduce``) runs it beside the paper's controllers.
    color
        Its colour in the reproduction's figures (a matplotlib colour).
    builtin
        Set by the registry: the law lives in the package (its tick is compiled once,
        cached, and exported ahead of time); False for a plugin (its tick is linked
        against its kernel in each process, on numba's JIT).
    """

    name: str
    summary: str
    controller: Callable[..., Any]
    params: type[Model] | None = None
    signals: Mapping[str, str] = field(default_factory=dict)
    tuning: tuple[str, ...] = ()
    reproduction: bool = False
    color: str = ""
    builtin: bool = False

    def __post_init__(self) -> None:
        if not self.name or not all(c.islower() or c.isdigit() or c == "_" for c in self.name):
            raise LawError(self.name, "a name is lowercase letters, digits and _")
        extra = sorted(set(self.signals) - set(SIGNAL_SLOTS))
        if extra:
            raise LawError(self.name, f"signals {extra} are not recorded slots (one of {', '.join(SIGNAL_SLOTS)})")
        object.__setattr__(self, "signals", MappingProxyType(dict(self.signals)))

    def default_params(self) -> Model | None:
        """The law's parameters when its table is absent (its model's defaults), or None."""
        return None if self.params is None else self.params()


_LAWS: dict[str, Law] = {}
_LOCK = threading.RLock()
_DISCOVERED = False


def register(law: Law, *, replace: bool = False) -> Law:
    """Add ``law`` to the registry and return it (``builtin`` set from where it is defined).

    Raises :class:`LawError` when another law of that name is registered (unless ``replace``).
    """
    builtin = law.controller.__module__.startswith("puncture_rt.")
    if builtin != law.builtin:
        law = Law(**{**{f: getattr(law, f) for f in law.__dataclass_fields__}, "builtin": builtin})
    with _LOCK:
        old = _LAWS.get(law.name)
        if old is not None and not replace and old.controller is not law.controller:
            raise LawError(law.name, f"is registered already (by {old.controller.__module__})")
        _LAWS[law.name] = law
    return law


def unregister(name: str) -> None:
    """Remove a law registered in-process (tests)."""
    with _LOCK:
        _LAWS.pop(name, None)


def _load_entry_point(ep: metadata.EntryPoint) -> None:
    try:
        obj = ep.load()
    except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the others
        print(f"puncture-rt: controller plugin {ep.name!r} ({ep.value}) cannot be loaded: "
              f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return
    if isinstance(obj, Law):
        if obj.name != ep.name:
            print(f"puncture-rt: controller plugin entry point {ep.name!r} names law {obj.name!r}; "
                  "registered as the law's own name", file=sys.stderr)
        register(obj)
    # else: a module, which registered its laws on import


def discover() -> None:
    """Import the package's law modules and load the installed plugins (once per process)."""
    global _DISCOVERED
    with _LOCK:
        if _DISCOVERED:
            return
        _DISCOVERED = True
        for mod in BUILTIN_MODULES:
            importlib.import_module(mod)
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            _load_entry_point(ep)


def laws() -> tuple[Law, ...]:
    """Every registered law: the package's in their order, then plugins by name."""
    discover()
    with _LOCK:
        items = list(_LAWS.values())
    return tuple([x for x in items if x.builtin] + sorted((x for x in items if not x.builtin), key=lambda x: x.name))


def names() -> list[str]:
    """The registered laws' names (the CLI's ``--controller`` choices)."""
    return [x.name for x in laws()]


def get(name: str) -> Law:
    """The law called ``name``; :class:`LawError` listing the known names when there is none."""
    discover()
    law = _LAWS.get(str(getattr(name, "value", name)))
    if law is None:
        raise LawError(str(name), f"no such controller {str(name)!r} (one of " + ", ".join(names()) + ")")
    return law


def reproduction_laws() -> tuple[Law, ...]:
    """The laws the reproduction runs (its tables and figures)."""
    return tuple(x for x in laws() if x.reproduction)


def canonical(name: str) -> str:
    """The registered name of ``name`` (a plain string or a ``ControllerName``); :class:`LawError` if unknown."""
    return get(name).name
