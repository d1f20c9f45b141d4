"""Constants shared by the 2D and 3D Warp kernels (one struct, set once per run)."""

from __future__ import annotations

import warp as wp


@wp.struct
class Constants:
    dt: float
    mu: float
    lam: float
    kf: float
    ks: float
    kt: float
    rho_f: float
    fibre_deg: float
    alpha: float
    inv_sigc2: float
    l0sq: float
    dt_over_eta: float
    zeta: float
    residual: float
    viscosity: float
    damping_factor: float
    support_mu_g_dt: float
    ground_mu: float
    damage_on: int
