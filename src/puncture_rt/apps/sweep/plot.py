"""The summary plot of a sweep (matplotlib, the ``plot`` extra).

One panel per controller. With one swept number: the metric (mean over seeds) against it,
faulted runs marked ×. With two or more: the first two swept numbers as axes, each run a
dot coloured by the metric, faulted runs ×. With none: one bar per controller.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from puncture_rt.core.errors import RecordingError
from puncture_rt.core.output import save_figure
from puncture_rt.apps.sweep.results import Row


def _numeric(table: Sequence[Row], key: str) -> bool:
    vals = [r[key] for r in table if r.get(key) is not None]
    return bool(vals) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals)


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and math.isfinite(v)


def plot_summary(path: Path, table: Sequence[Row], keys: Sequence[str], *, metric: str = "force_rmse_uN",
                 title: str = "", force: bool = False, inputs: Sequence[str | Path | None] = ()) -> None:
    """Write the summary plot of ``table`` (swept ``keys``) to ``path`` (PNG, SVG or PDF).

    Written by the output policy (:func:`~puncture_rt.core.output.save_figure`): never onto
    one of ``inputs``, an existing file only with ``force``, no partial file on a failure.

    Raises
    ------
    RecordingError
        matplotlib is missing or the file cannot be written.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise RecordingError(path=path, reason="the summary plot needs matplotlib "
                                               "(pip install 'puncture-rt[plot]'); use --no-plot") from None
    nums = [k for k in keys if _numeric(table, k)]
    controllers = sorted({str(r["controller"]) for r in table})
    fig, axes = plt.subplots(1, len(controllers), figsize=(4.2 * len(controllers), 3.6), squeeze=False)
    for ax, name in zip(axes[0], controllers, strict=True):
        mine = [r for r in table if r["controller"] == name]
        faulted = [r for r in mine if r.get("fault") or r.get("error")]
        if not nums:
            vals = [r[metric] for r in mine if _finite(r.get(metric))]
            ax.bar([0], [sum(vals) / len(vals) if vals else 0.0])
            ax.set_xticks([0], [f"{len(faulted)}/{len(mine)} faulted"])
        elif len(nums) == 1:
            k = nums[0]
            by: dict[float, list[float]] = defaultdict(list)
            for r in mine:
                if _finite(r.get(metric)) and not (r.get("fault") or r.get("error")):
                    by[float(r[k])].append(float(r[metric]))
            xs = sorted(by)
            if not xs:
                ax.text(0.5, 0.5, "every run faulted", transform=ax.transAxes, ha="center", va="center")
                ax.set_yticks([])
            ax.plot(xs, [sum(by[x]) / len(by[x]) for x in xs], "o-", label=f"{metric} (mean over seeds)")
            if faulted:
                ax.plot([float(r[k]) for r in faulted], [0.0] * len(faulted), "x", color="tab:red",
                        transform=ax.get_xaxis_transform(), clip_on=False, label="fault")
            ax.set_xlabel(k)
            ax.set_ylabel(metric)
            if xs and all(v > 0 for x in xs for v in by[x]):
                from matplotlib.ticker import FormatStrFormatter

                ax.set_yscale("log")
                ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
                ax.yaxis.set_minor_formatter(FormatStrFormatter("%g"))
                ax.tick_params(axis="y", which="minor", labelsize=6)
            ax.legend(fontsize=7)
        else:
            kx, ky = nums[0], nums[1]
            ok = [r for r in mine if _finite(r.get(metric)) and not (r.get("fault") or r.get("error"))]
            sc = ax.scatter([float(r[kx]) for r in ok], [float(r[ky]) for r in ok],
                            c=[math.log10(max(float(r[metric]), 1e-12)) for r in ok], cmap="viridis", s=24)
            if ok:
                fig.colorbar(sc, ax=ax, label=f"log10 {metric}")
            if faulted:
                ax.scatter([float(r[kx]) for r in faulted], [float(r[ky]) for r in faulted], marker="x",
                           color="tab:red", label="fault")
                ax.legend(fontsize=7)
            ax.set_xlabel(kx)
            ax.set_ylabel(ky)
        ax.set_title(name, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110, force=force, inputs=inputs)
    finally:
        plt.close(fig)
