"""The slots of the simulated plant's flat containers: :attr:`Plant.state` (``S_*``) and
:attr:`Plant.params` (``P_*``), shared by the plant's kernels (:mod:`puncture_rt.hal.sim.physics`).

A dish of embryos (``[sim.environment.dish]``) follows ``P_SIZE`` in the parameters:
(k_e, puncture force) of embryo i at ``P_SIZE + 2i``.
"""

from __future__ import annotations

# Plant.state indices
S_T = 0            # plant time, s
S_X = 1            # position, µm
S_V = 2            # velocity, µm/s
S_U = 3            # amplifier output, V
S_H = 4            # Bouc–Wen state, V
S_F = 5            # contact force, µN
S_TARGET = 6       # amplifier target output, V
S_PUNCTURED = 7    # 0/1, latched
S_PUNCTURE_T = 8   # puncture time, s (NaN before)
S_M_USED = 9       # mass the ZOH was computed for, kg
S_WEIGHT = 10      # load weight, µN
S_ZOH = 11         # Φ00, Φ01, Φ10, Φ11, Γ0, Γ1 (6 slots)
S_EMBRYO = 17      # the embryo under the needle: its index in the dish (0 without one)
S_KE = 18          # its chorion k_e, µN/µmⁿ (the environment's k_e without a dish)
S_PF = 19          # its puncture force, µN
S_SIZE = 20

# Plant.params indices
P_DT = 0
P_GAIN = 1
P_OUT_MIN = 2
P_OUT_MAX = 3
P_K = 4
P_B = 5
P_T = 6
P_M_STAGE = 7
P_AMP_ON = 8
P_AMP_A = 9
P_AMP_MEAN_C = 10
P_SLEW = 11
P_HYST_ON = 12
P_BW_A = 13
P_BW_B = 14
P_BW_G = 15
P_EMBRYO = 16
P_KE = 17
P_BE = 18
P_NE = 19
P_XE = 20
P_PF = 21
P_PD = 22
P_RES = 23
P_FRIC = 24
P_GRAVITY = 25
P_MASS_VARIES = 26
P_LOAD_RAMPS = 27    # 1: increasing load (ramp_mass_kg), 0: constant extra mass P_LOAD_KG
P_LOAD_KG = 28
P_LOAD_START = 29
P_LOAD_END = 30
P_LOAD_RAMP_S = 31
P_DIST_ON = 32       # 1: any [sim.disturbance] term is non-zero
P_DIST_BIAS = 33     # constant stage force, µN
P_DIST_AMP = 34      # sinusoidal stage force amplitude, µN
P_DIST_W = 35        # its angular frequency, rad/s
P_DRIFT_FRAC = 36    # piezo gain drift once warm, relative
P_DRIFT_TAU = 37     # its time constant, s
P_COULOMB = 38       # Coulomb friction on the stage, µN
P_DISH_N = 39        # embryos in the dish (0: none, the one embryo of P_KE, P_PF)
P_DISH_CLEAR = 40    # the next embryo comes once the needle is this far behind x_e, µm
P_SIZE = 41          # the dish follows: (k_e, puncture force) of embryo i at P_SIZE + 2i
