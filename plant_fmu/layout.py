"""Layouts shared by every part of the physics: parameter, state and output vectors,
and the status codes of a step.

Parameters travel as one flat ``float64`` vector whose layout is given by the ``P_*``
indices below (the frozen dataclasses in :mod:`plant_fmu.params` build it); the state
is ``x = [y, ydot, pa, pb]``. Plain module constants: numba folds them into the
compiled code.
"""

from __future__ import annotations

__all__ = [
    "AUX_F_FRICTION",
    "AUX_F_PNEUMATIC",
    "AUX_MDOT_1",
    "AUX_MDOT_2",
    "AUX_MDOT_3",
    "AUX_MDOT_4",
    "AUX_OPEN_1",
    "AUX_OPEN_2",
    "AUX_OPEN_3",
    "AUX_OPEN_4",
    "ERR_BAD_STEP",
    "ERR_HISTORY_FULL",
    "ERR_NONFINITE",
    "ERR_PHYSICS",
    "ERR_TOO_MUCH_WORK",
    "N_AUX",
    "N_PARAMS",
    "N_STATE",
    "N_VALVES",
    "OK",
    "P_AREA_A",
    "P_AREA_B",
    "P_ATM",
    "P_CRITICAL_RATIO",
    "P_CV_NEG",
    "P_CV_POS",
    "P_C_CHOKED",
    "P_C_DIS",
    "P_C_FILL",
    "P_DEAD_VOLUME_A",
    "P_DEAD_VOLUME_B",
    "P_FC_NEG",
    "P_FC_POS",
    "P_FS_NEG",
    "P_FS_POS",
    "P_GAMMA",
    "P_GAS_CONSTANT",
    "P_MASS",
    "P_STROKE",
    "P_SUBSTEP",
    "P_SUPPLY",
    "P_TAU_CLOSE",
    "P_TAU_OPEN",
    "P_TEMPERATURE",
    "P_VS_NEG",
    "P_VS_POS",
    "X_PA",
    "X_PB",
    "X_Y",
    "X_YDOT",
]

# --- parameter vector layout -------------------------------------------------
P_AREA_A = 0  # m^2, chamber A piston area A_a
P_AREA_B = 1  # m^2, chamber B piston area A_b
P_STROKE = 2  # m, stroke L
P_TEMPERATURE = 3  # K, air temperature T
P_SUPPLY = 4  # Pa abs, supply pressure P_s
P_ATM = 5  # Pa abs, atmospheric pressure P_0
P_MASS = 6  # kg, total moving mass M
P_TAU_OPEN = 7  # s, energizing delay tau_d,open
P_TAU_CLOSE = 8  # s, de-energizing delay tau_d,close
P_C_FILL = 9  # (m kg)^0.5, filling coefficient c_fill
P_C_DIS = 10  # m s, discharging coefficient c_dis
P_C_CHOKED = 11  # m s, choked flow coefficient c_choked
P_FS_POS = 12  # N, static friction F_s,p
P_FS_NEG = 13  # N, static friction F_s,n
P_FC_POS = 14  # N, Coulomb friction F_c,p
P_FC_NEG = 15  # N, Coulomb friction F_c,n
P_CV_POS = 16  # N s/m, viscous coefficient C_v,p
P_CV_NEG = 17  # N s/m, viscous coefficient C_v,n
P_VS_POS = 18  # m/s, Stribeck velocity v_s,p
P_VS_NEG = 19  # m/s, Stribeck velocity v_s,n
P_GAMMA = 20  # -, ratio of specific heats
P_GAS_CONSTANT = 21  # J/(kg K), specific gas constant of air
P_DEAD_VOLUME_A = 22  # m^3, dead volume of chamber A (not in the paper)
P_DEAD_VOLUME_B = 23  # m^3, dead volume of chamber B (not in the paper)
P_CRITICAL_RATIO = 24  # -, choked/subsonic pressure ratio (0.53 in (16)-(17))
P_SUBSTEP = 25  # s, largest internal integration sub-step
N_PARAMS = 26

# --- state vector layout -----------------------------------------------------
X_Y = 0
X_YDOT = 1
X_PA = 2
X_PB = 3
N_STATE = 4

# --- auxiliary outputs of advance() ------------------------------------------
AUX_OPEN_1 = 0  # 1.0 if valve 1 flows at the end of the step
AUX_OPEN_2 = 1
AUX_OPEN_3 = 2
AUX_OPEN_4 = 3
AUX_MDOT_1 = 4  # kg/s through valve 1 (into chamber A), eq. (12)
AUX_MDOT_2 = 5  # kg/s through valve 2 (out of chamber A), eq. (13)
AUX_MDOT_3 = 6  # kg/s through valve 3 (into chamber B), eq. (14)
AUX_MDOT_4 = 7  # kg/s through valve 4 (out of chamber B), eq. (15)
AUX_F_FRICTION = 8  # N, friction force F_f, eq. (19)
AUX_F_PNEUMATIC = 9  # N, pneumatic force F_p = pa A_a - pb A_b
N_AUX = 10

#: V1 fills A, V2 exhausts A, V3 fills B, V4 exhausts B.
N_VALVES = 4

# --- status codes ------------------------------------------------------------
OK = 0
ERR_NONFINITE = 1  # the state became NaN or infinite
ERR_HISTORY_FULL = 2  # more than HISTORY_LEN command changes within tau_max
ERR_BAD_STEP = 3  # step size not positive and finite, or time went backwards
ERR_PHYSICS = 4  # the state left physics (see state_is_physical)
ERR_TOO_MUCH_WORK = 5  # one call would need more than MAX_SUBSTEPS_PER_CALL sub-steps
