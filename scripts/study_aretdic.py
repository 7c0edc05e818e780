#!/usr/bin/env python3
"""Evidence for the ARETDIC finding: the −ż(t−Δt) term and the high-frequency limit cycle.

For ARETDIC (as printed), ARETDIC_NOZDOT (the same without −ż(t−Δt) in Q) and ARETDIC_I,
on the default simulated rig and on an idealized one (no noise, hysteresis, amplifier
lag or sensor delay), this prints JSON: force RMSE/MAX, the supervisor's verdict, the
frequency of u's largest spectral peak and the rms of u above 500 Hz (the chatter).

    .venv/bin/python scripts/study_aretdic.py --duration 6 --rig hal/sim-stiff.toml
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.analysis.metrics import running_samples
from puncture_rt.config._base import apply_overrides, validate
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import LoadedConfig, resolve
from puncture_rt.config.rig import RigConfig
from puncture_rt.run.clocks.lockstep import simulate

ROOT = Path(__file__).resolve().parent.parent
IDEAL = ["sim.position_sensor.delay_samples=0", "sim.position_sensor.noise_rms=0.0",
         "sim.force_sensor.noise_rms=0.0", "sim.hysteresis.enabled=false", "sim.amplifier.enabled=false",
         "sim.quantize=false", "sim.position_sensor.bandwidth_hz=1e6", "sim.force_sensor.bandwidth_hz=1e6"]


def _rig(ideal: bool, rig_file: Path) -> RigConfig:
    with rig_file.open("rb") as fh:
        data = tomllib.load(fh)
    return validate(RigConfig, apply_overrides(data, IDEAL if ideal else [], source="study"), source="study")


def _one(job: tuple[str, str, bool, float, str]) -> dict[str, Any]:
    controller, scenario, ideal, duration, rig_file = job
    base = resolve(ROOT / "configs" / f"paper-{scenario}.toml")
    cfg = LoadedConfig(run=base.run, rig=_rig(ideal, Path(rig_file)), run_source=base.run_source, rig_source="study")
    res = simulate(cfg, controller=ControllerName(controller), duration_s=duration)
    s = running_samples(res.samples)
    u = s["u_v"][len(s) // 5:]  # past the start transient
    du = u - u.mean()
    spec = np.abs(np.fft.rfft(du)) / len(du)
    freq = np.fft.rfftfreq(len(du), cfg.run.gains.dt_s)
    hi = freq > 500.0
    # rms of the part of u above 500 Hz (Parseval on the one-sided spectrum)
    hf_rms = float(np.sqrt(2.0 * np.sum(spec[hi] ** 2))) if hi.any() else 0.0
    o = res.summary.overall
    fault = res.summary.fault
    return {"controller": controller, "scenario": scenario, "rig": "ideal" if ideal else "default",
            "force_rmse_uN": o.force.rmse_uN if o else None, "force_max_uN": o.force.max_uN if o else None,
            "fault": fault.check if fault else None,
            "u_peak_hz": float(freq[1:][spec[1:].argmax()]), "u_above_500Hz_rms_V": hf_rms}


def main() -> int:
    """Run the study and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--rig", default=str(ROOT / "hal" / "sim.toml"), help="rig file (idealized in the second half)")
    args = ap.parse_args()
    jobs = [(c, sc, ideal, args.duration, args.rig) for ideal in (False, True) for sc in ("cosine", "compound")
            for c in ("aretdic", "aretdic_nozdot", "aretdic_i")]
    with ProcessPoolExecutor() as pool:
        rows = list(pool.map(_one, jobs))
    print(json.dumps({"duration_s": args.duration, "rig": args.rig, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
