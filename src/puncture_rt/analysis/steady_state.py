"""Steady-state predictions of the HC impedance model (eqs. 5–7)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from puncture_rt.config.controller import Environment, Impedance


@dataclass(frozen=True, slots=True)
class SteadyState:
    """Predicted steady state for a constant f_d and x_d.

    Attributes are in µm and µN; ``k_bar_e`` in µN/µm.
    """

    f_d_uN: float
    x_d_um: float
    k_bar_e_uN_per_um: float
    e_ps_um: float
    e_fs_uN: float
    x_ss_um: float
    f_ss_uN: float
    x_d_zero_force_error_um: float

    def to_dict(self) -> dict[str, float]:
        """JSON-ready form."""
        return asdict(self)


def steady_state(impedance: Impedance, env: Environment, *, f_d_uN: float, x_d_um: float) -> SteadyState:
    """Evaluate eqs. 5–7.

    k̄_e = n·k_e·(f_d/k_e)^((n−1)/n),
    e_ps ≈ k_f/(k_d + k_f·k̄_e)·[n·f_d + k̄_e·(x_e − x_d)]   (eq. 5),
    e_fs ≈ −k_d/(k_d + k_f·k̄_e)·[n·f_d + k̄_e·(x_e − x_d)]  (eq. 6),
    x_d for e_fs = 0: x_e + n·f_d/k̄_e                        (eq. 7).

    Parameters
    ----------
    impedance
        m_d, b_d, k_d, k_f (only k_d and k_f matter at steady state).
    env
        Hunt–Crossley k_e (µN/µmⁿ), n and x_e (µm).
    f_d_uN, x_d_um
        Constant references, µN and µm; f_d must be > 0 (the linearization point).
    """
    if f_d_uN <= 0.0:
        raise ValueError(f"f_d must be > 0 µN for the linearization of eqs. 5–6, got {f_d_uN}")
    n = env.n
    kbar = n * env.k_e * (f_d_uN / env.k_e) ** ((n - 1.0) / n)
    bracket = n * f_d_uN + kbar * (env.x_e_um - x_d_um)
    den = impedance.k_d + impedance.k_f * kbar
    e_ps = impedance.k_f / den * bracket
    e_fs = -impedance.k_d / den * bracket
    return SteadyState(
        f_d_uN=f_d_uN, x_d_um=x_d_um, k_bar_e_uN_per_um=kbar, e_ps_um=e_ps, e_fs_uN=e_fs,
        x_ss_um=x_d_um + e_ps, f_ss_uN=f_d_uN + e_fs, x_d_zero_force_error_um=env.x_e_um + n * f_d_uN / kbar,
    )
