"""One state vector for every phase: names, indices and units.

x = [w_e, p_im, p_em, w_tc, w_tr, theta_tw, theta_bl, w_w, E_gen, m_fuel]. The first nine are the
physical states of [P] (E_gen is the integral (6)); ``m_fuel`` is the fuel-mass
quadrature of eq. (26), carried in the same vector so that one RK4 integrates all of them.
"""

from __future__ import annotations

W_E, P_IM, P_EM, W_TC, W_TR, TH_TW, TH_BL, W_W, E_GEN, M_FUEL = range(10)
N_Z = 10  # integrated components (states + fuel quadrature)
N_X = 9  # physical states

STATE_NAMES: tuple[str, ...] = (
    "w_e",
    "p_im",
    "p_em",
    "w_tc",
    "w_tr",
    "theta_tw",
    "theta_bl",
    "w_w",
    "E_gen",
)
STATE_UNITS: tuple[str, ...] = ("rad/s", "Pa", "Pa", "rad/s", "rad/s", "rad", "rad", "rad/s", "J")

U_MF, U_WG, P_GEN = range(3)
N_U = 3
CONTROL_NAMES: tuple[str, ...] = ("u_mf", "u_wg", "P_gen")
CONTROL_UNITS: tuple[str, ...] = ("mg/cycle", "-", "W")
