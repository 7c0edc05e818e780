"""Build a loop body from a resolved configuration: the one place controllers meet the HAL.

The tick calls the controller here: an in-package law runs in the package's tick
(:data:`~puncture_rt.tick.kernel.BUILTIN`, the laws behind one dispatch); a plugin's law in
twins of the tick's kernels linked against its own kernels (:func:`tick_kernels`).
"""

from __future__ import annotations

import sys

from puncture_rt.core.compile import jit
from puncture_rt.blocks.controllers.base import Controller
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import LoadedConfig
from puncture_rt.config.run import GapPolicy
from puncture_rt.blocks.controllers import make_controller
from puncture_rt.hal.rig import Rig, make_rig
from puncture_rt.tick.body import LoopBody, Sink
from puncture_rt.tick.kernel import BUILTIN, TickKernels
from puncture_rt.blocks.faults import FaultInjector
from puncture_rt.blocks.supervisor import Supervisor
from puncture_rt.blocks.references.sequence import PhaseSequence


def build_body(cfg: LoadedConfig, sink: Sink, *, controller: ControllerName | str | None = None,
               rig: Rig | None = None, arena: jit.Arena | None = None) -> LoopBody:
    """Wire rig, controller, references, supervisor and faults into a :class:`LoopBody`.

    The rig is created (not opened) unless one is passed in. Every component's
    containers are made inside one :func:`puncture_rt.core.compile.jit.arena` (``arena``: the one a
    passed-in rig was built in), so that a tick is one kernel call with few arguments.
    """
    run = cfg.run
    name = controller or run.controller
    with jit.arena(arena) as ar:
        seqn = PhaseSequence(run.scenario, run.impedance)
        ctl = make_controller(name, run.gains, seqn.phases[0].impedance, run.law_params(name))
        the_rig = rig if rig is not None else make_rig(cfg.rig, seed=run.seed,
                                                       period_ns=round(run.gains.dt_s * 1e9))
        return LoopBody(
            rig=the_rig,
            controller=ctl,
            sequence=seqn,
            supervisor=Supervisor(run.supervisor, cfg.rig, run.gains.dt_s),
            faults=FaultInjector(run.faults),
            sink=sink,
            safe_voltage_V=run.supervisor.safe_voltage_V,
            stop_slew_V_per_s=run.supervisor.stop_slew_V_per_s,
            dt_s=run.gains.dt_s,
            gap_policy=run.loop.gap_policy is GapPolicy.HOLD,
            arena=ar,
            kernels=tick_kernels(ctl),
        )


#: the twins already linked in this process, by the law's (step, applied) kernels
_LINKED: dict[tuple[int, int], TickKernels] = {}


def tick_kernels(controller: Controller) -> TickKernels:
    """The tick's kernels for ``controller``'s law.

    An in-package law (its code at ``params[0]`` in :mod:`puncture_rt.blocks.controllers.dispatch`)
    runs in :data:`~puncture_rt.tick.kernel.BUILTIN`. Any other law (a plugin's) gets twins
    of the tick's kernels with ``law_step``/``law_applied`` bound to its own kernels
    (:func:`puncture_rt.core.compile.jit.relink`), compiled on numba's JIT once per process;
    on the ahead-of-time path, which cannot hold them, this is said in one line on stderr.
    """
    step, applied = type(controller).step_kernel, type(controller).applied_kernel
    if controller.law >= 0 and type(controller).__module__.startswith("puncture_rt."):
        return BUILTIN
    key = (id(step), id(applied))
    if key not in _LINKED:
        if jit._AOT is not None:
            print(f"puncture-rt: controller {controller.name!r} is not in the ahead-of-time kernels (a plugin's law): "
                  "its tick is compiled on numba's JIT for this process", file=sys.stderr)
        swap = {"law_step": step, "law_applied": applied}
        _LINKED[key] = TickKernels(*jit.relink(BUILTIN, swap))
    return _LINKED[key]
