"""Live gain changes of ``run`` (``cmd set --rig NAME gains.k1=20``), like Simulink's external mode.

A change goes through three places, each doing one thing:

1. the I/O process validates it with the config schema (:func:`plan_gain_change`: the
   run file's bounds and validators, then whether the running law has the gain); a
   refusal carries the reason and changes nothing;
2. the loop process applies it between two ticks (:func:`apply_gain`), at a mailbox poll:
   one float written into the law's parameter container (the same memory the compiled
   tick reads), no allocation;
3. the I/O process records it as a ``gain_change`` event with the old and new values.

Live gains are the reaching-law gains k1, k2, k3 of eq. 18, of the laws that have one
(ARTDIC, ARETDIC_I, ARETDIC and its variant; TDIC has none). k1 and k2 scale static
terms of s: u steps with them, as a proportional gain change does. k3 scales an integral,
(k3/2)·∫sign(s) dt: it is made bumpless by rescaling the integral so that the term is
continuous across the change (∫' = ∫·k3/k3'). The impedance is per phase (the scenario
sets it) and is not changed live.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from pydantic import ValidationError

from puncture_rt.blocks.controllers.base import Controller
from puncture_rt.blocks.controllers.laws import ARETDIC, ARETDIC_I, ARTDIC
from puncture_rt.config import laws
from puncture_rt.config.run import RunConfig
from puncture_rt.core.errors import UsageError

#: The gains that can change live, by wire slot (the ring's ``SET_PARAM``).
LIVE_GAINS: Final[tuple[str, ...]] = ("k1", "k2", "k3")
_K1, _K2, _K3 = range(3)


@dataclass(frozen=True)
class GainChange:
    """A validated live change.

    Attributes
    ----------
    key
        ``gains.k1``, ...
    slot
        Index in :data:`LIVE_GAINS` (the wire code of the gain).
    old, new
        The values before and after (units of the run file's ``gains``).
    """

    key: str
    slot: int
    old: float
    new: float


def plan_gain_change(run: RunConfig, controller: str, assignment: str,
                     current: dict[str, float] | None = None) -> GainChange:
    """Validate ``assignment`` (``"gains.k1=20"``) for the running law.

    Parameters
    ----------
    run
        The run's resolved configuration.
    controller
        The law that runs.
    assignment
        ``gains.<name>=<value>``.
    current
        Gains already changed live in this run (their values replace the file's).

    Raises
    ------
    UsageError
        Malformed, not a live gain, not a gain of this law, or refused by the config
        schema (the message names the bound).
    """
    key, sep, raw = assignment.partition("=")
    key = key.strip()
    if not sep or not key.startswith("gains."):
        raise UsageError(option="set", value=assignment, rule="must look like gains.<name>=<value>")
    name = key[len("gains."):]
    if name not in LIVE_GAINS:
        raise UsageError(option="set", value=key,
                         rule=f"live changes take {', '.join('gains.' + g for g in LIVE_GAINS)} (eq. 18)")
    law = laws.get(controller)  # the registry's: a law whose controller has the super-twisting reaching law
    if not (isinstance(law.controller, type) and issubclass(law.controller, (ARTDIC, ARETDIC_I, ARETDIC))):
        raise UsageError(option="set", value=key, rule=f"{law.name} has no reaching law (eq. 18)")
    try:
        value = float(raw)
    except ValueError:
        raise UsageError(option="set", value=raw.strip(), rule=f"{key} takes a number") from None
    gains = run.gains.model_dump()
    gains.update(current or {})
    old = float(gains[name])
    data = run.model_dump()
    data["gains"] = {**gains, name: value}
    try:
        RunConfig.model_validate(data)  # every bound and cross-field rule of a run file
    except ValidationError as exc:
        err = exc.errors()[0]
        raise UsageError(option="set", value=f"{key}={raw.strip()}", rule=str(err["msg"])) from None
    return GainChange(key=key, slot=LIVE_GAINS.index(name), old=old, new=value)


def apply_gain(controller: Controller, slot: int, value: float) -> bool:
    """Write a validated gain into the running law's parameters (loop thread, between ticks).

    No allocation: one or two floats of the law's containers. Returns False (nothing
    changed) for a law without a reaching law or an unknown slot.
    """
    if not isinstance(controller, (ARTDIC, ARETDIC_I, ARETDIC)):
        return False
    reach = controller.reach
    if slot == _K1:
        reach.k1 = value
    elif slot == _K2:
        reach.k2 = value
    elif slot == _K3:
        half = 0.5 * value
        if reach.half_k3 > 0.0:
            reach.sign_integral = reach.sign_integral * reach.half_k3 / half  # bumpless: (k3/2)·∫ continuous
        reach.half_k3 = half
    else:
        return False
    return True
