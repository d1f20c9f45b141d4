"""Warp kernels of the 2D (plane-stress) AnisoMPM substep.

Kept in a module of their own so that Warp compiles only the 2D kernels for a 2D
run (Warp compiles a Python module's kernels together, on first launch).

Grid sums are accumulated as 64-bit fixed-point integers: integer atomics are
associative, so a run gives the same bits whatever order the GPU's threads add in.
"""

from __future__ import annotations

import warp as wp

from ._kernel_common import Constants

# forward simulation only: no adjoint kernels (half the compile time)
wp.set_module_options({"enable_backward": False})


@wp.struct
class GridInfo:
    lo: wp.vec2
    dx: float
    inv_dx: float
    nx: int
    ny: int
    wall: int
    ground_slack: float
    scale_m: float
    scale_p: float
    scale_w: float


@wp.func
def _bspline(fx: float):
    # quadratic B-spline weights of the three nodes around a particle,
    # for fx = x/dx - base in [0.5, 1.5)
    w = wp.vec3(0.5 * (1.5 - fx) * (1.5 - fx), 0.75 - (fx - 1.0) * (fx - 1.0),
                0.5 * (fx - 0.5) * (fx - 0.5))
    return w


@wp.func
def _gripper_velocity(k: int, t: float, g_vel: wp.array(dtype=wp.vec2),
                      g_start: wp.array(dtype=float), g_dur: wp.array(dtype=float)):
    if t >= g_start[k] and t < g_start[k] + g_dur[k]:
        return g_vel[k]
    return wp.vec2(0.0, 0.0)


@wp.func
def _gripper_centre(k: int, t: float, g_c0: wp.array(dtype=wp.vec2), g_vel: wp.array(dtype=wp.vec2),
                    g_start: wp.array(dtype=float), g_dur: wp.array(dtype=float)):
    s = wp.clamp(t - g_start[k], 0.0, g_dur[k])
    return g_c0[k] + g_vel[k] * s


@wp.func
def _qr_stress(F: wp.mat22, a: wp.vec2, kf: float, ks: float, kt: float, lam: float,
               rho_f: float, g: float, gf: float):
    """Kirchhoff stress of the QR-based anisotropic model (Jiang et al. 2017).

    F D = Q R with D = [a, a_perp]; psi = kf/2 (r11-1)^2 (+ stiffening) + g ks/2 r12^2
    + g kt/2 (r22-1)^2 + lam'/2 (J-1)^2, lam' = g lam when J >= 1.  tau = Q S Q^T,
    S the upper triangle of dpsi/dR R^T mirrored (no R inverse needed).
    """
    ap = wp.vec2(-a[1], a[0])
    f1 = F * a
    f2 = F * ap
    r11 = wp.max(wp.length(f1), 1.0e-12)
    q1 = f1 / r11
    q2 = wp.vec2(-q1[1], q1[0])
    r12 = wp.dot(q1, f2)
    r22 = wp.dot(q2, f2)  # negative when the particle is inverted
    J = r11 * r22
    lam_e = lam
    if J >= 1.0:
        lam_e = g * lam
    s = r11 - 1.0
    fibre = kf * gf * (s + rho_f * wp.max(s, 0.0) * wp.max(s, 0.0))
    vol = lam_e * (J - 1.0)
    G11 = fibre + vol * r22
    G12 = g * ks * r12
    G22 = g * kt * (r22 - 1.0) + vol * r11
    S11 = G11 * r11 + G12 * r12
    S12 = G12 * r22
    S22 = G22 * r22
    Q = wp.mat22(q1[0], q2[0], q1[1], q2[1])
    S = wp.mat22(S11, S12, S12, S22)
    return Q * S * wp.transpose(Q)


@wp.func
def _polar_rotation(F: wp.mat22):
    c = F[0, 0] + F[1, 1]
    s = F[1, 0] - F[0, 1]
    n = wp.sqrt(c * c + s * s)
    if n < 1.0e-12:
        return wp.identity(n=2, dtype=float)
    c = c / n
    s = s / n
    return wp.mat22(c, -s, s, c)


@wp.func
def _tensile_part(sig: wp.mat22):
    a = sig[0, 0]
    b = sig[0, 1]
    c = sig[1, 1]
    m = 0.5 * (a + c)
    rad = wp.sqrt(0.25 * (a - c) * (a - c) + b * b)
    l1 = m + rad
    l2 = m - rad
    th = 0.5 * wp.atan2(2.0 * b, a - c)
    v1 = wp.vec2(wp.cos(th), wp.sin(th))
    v2 = wp.vec2(-v1[1], v1[0])
    return wp.max(l1, 0.0) * wp.outer(v1, v1) + wp.max(l2, 0.0) * wp.outer(v2, v2)


@wp.kernel
def p2g(
    x: wp.array(dtype=wp.vec2),
    v: wp.array(dtype=wp.vec2),
    C: wp.array(dtype=wp.mat22),
    F: wp.array(dtype=wp.mat22),
    fibre: wp.array(dtype=wp.vec2),
    damage: wp.array(dtype=float),
    lap: wp.array(dtype=float),
    drive: wp.array(dtype=float),
    vol0: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    held: wp.array(dtype=wp.int32),
    k: Constants,
    grid: GridInfo,
    gsum: wp.array3d(dtype=wp.int64),
):
    p = wp.tid()
    Fp = F[p]
    a0 = fibre[p]
    d = damage[p]
    if k.damage_on != 0 and held[p] < 0:
        # AnisoMPM damage update, driven by the undegraded isotropic-fibre stress
        tau_e = _qr_stress(Fp, a0, k.mu, k.mu, k.mu, k.lam, 0.0, 1.0, 1.0)
        J = wp.determinant(Fp)
        if J > 1.0e-6:
            sig_plus = _tensile_part(tau_e / J)
            a = _polar_rotation(Fp) * a0
            A = wp.identity(n=2, dtype=float) + k.alpha * wp.outer(a, a)
            M = A * sig_plus
            contraction = M[0, 0] * M[0, 0] + 2.0 * M[0, 1] * M[1, 0] + M[1, 1] * M[1, 1]
            dtilde = k.zeta * wp.max(contraction * k.inv_sigc2 - 1.0, 0.0)
            drive[p] = wp.max(drive[p], dtilde)
            diff = (1.0 - d) * dtilde - (d - k.l0sq * lap[p])
            d = wp.min(d + k.dt_over_eta * wp.max(diff, 0.0), 1.0)
            damage[p] = d
    g = (1.0 - d) * (1.0 - d) * (1.0 - k.residual) + k.residual
    gf = 1.0 - k.fibre_deg * (1.0 - g)
    tau = _qr_stress(Fp, a0, k.kf, k.ks, k.kt, k.lam, k.rho_f, g, gf)
    Cp = C[p]
    if k.viscosity > 0.0:
        tau = tau + (g * k.viscosity * wp.determinant(Fp)) * (Cp + wp.transpose(Cp))
    m = mass[p]
    affine = (-k.dt * vol0[p] * 4.0 * grid.inv_dx * grid.inv_dx) * tau + m * Cp
    xp = (x[p] - grid.lo) * grid.inv_dx
    bi = wp.clamp(int(xp[0] - 0.5), 0, grid.nx - 3)
    bj = wp.clamp(int(xp[1] - 0.5), 0, grid.ny - 3)
    fx = xp - wp.vec2(float(bi), float(bj))
    wx = _bspline(fx[0])
    wy = _bspline(fx[1])
    mv = m * v[p]
    for i in range(3):
        for j in range(3):
            w = wx[i] * wy[j]
            dpos = (wp.vec2(float(i), float(j)) - fx) * grid.dx
            mom = w * (mv + affine * dpos)
            wp.atomic_add(gsum, bi + i, bj + j, 0, wp.int64(wp.round(mom[0] * grid.scale_p)))
            wp.atomic_add(gsum, bi + i, bj + j, 1, wp.int64(wp.round(mom[1] * grid.scale_p)))
            wp.atomic_add(gsum, bi + i, bj + j, 2, wp.int64(wp.round(w * m * grid.scale_m)))
            wp.atomic_add(gsum, bi + i, bj + j, 3, wp.int64(wp.round(w * d * grid.scale_w)))
            wp.atomic_add(gsum, bi + i, bj + j, 4, wp.int64(wp.round(w * grid.scale_w)))


@wp.kernel
def grid_update(
    gsum: wp.array3d(dtype=wp.int64),
    step: wp.array(dtype=wp.int32),
    k: Constants,
    grid: GridInfo,
    g_c0: wp.array(dtype=wp.vec2),
    g_vel: wp.array(dtype=wp.vec2),
    g_start: wp.array(dtype=float),
    g_dur: wp.array(dtype=float),
    g_radius: wp.array(dtype=float),
    g_release: wp.array(dtype=float),
    n_grippers: int,
    gravity: wp.vec2,
    ground_n: wp.vec2,
    ground_offset: float,
    ground_on: int,
    gv: wp.array2d(dtype=wp.vec2),
    gd: wp.array2d(dtype=float),
):
    i, j = wp.tid()
    mi = gsum[i, j, 2]
    if mi <= wp.int64(0):
        gv[i, j] = wp.vec2(0.0, 0.0)
        gd[i, j] = 0.0
        return
    m = float(mi) / grid.scale_m
    vel = wp.vec2(float(gsum[i, j, 0]), float(gsum[i, j, 1])) / (grid.scale_p * m)
    vel = vel * k.damping_factor + k.dt * gravity
    if k.support_mu_g_dt > 0.0:
        # Coulomb friction against the table under a top view: the weight presses
        # the wool down, so friction takes up to mu*g*dt of in-plane speed per step
        speed = wp.length(vel)
        if speed > 0.0:
            vel = vel * (wp.max(speed - k.support_mu_g_dt, 0.0) / speed)
    xn = grid.lo + wp.vec2(float(i), float(j)) * grid.dx
    t = float(step[0]) * k.dt
    for g in range(n_grippers):
        if t < g_start[g] or t >= g_release[g]:
            continue
        c = _gripper_centre(g, t, g_c0, g_vel, g_start, g_dur)
        if wp.length(xn - c) < g_radius[g]:
            vel = _gripper_velocity(g, t, g_vel, g_start, g_dur)
    if ground_on != 0:
        if wp.dot(ground_n, xn) - ground_offset <= -grid.ground_slack * grid.dx:
            vn = wp.dot(vel, ground_n)
            if vn < 0.0:
                vt = vel - vn * ground_n
                st = wp.length(vt)
                if st > 0.0:
                    vt = vt * (wp.max(st + k.ground_mu * vn, 0.0) / st)
                vel = vt
    # slip walls at the domain border keep particles inside the grid
    if i < grid.wall and vel[0] < 0.0:
        vel = wp.vec2(0.0, vel[1])
    if i >= grid.nx - grid.wall and vel[0] > 0.0:
        vel = wp.vec2(0.0, vel[1])
    if j < grid.wall and vel[1] < 0.0:
        vel = wp.vec2(vel[0], 0.0)
    if j >= grid.ny - grid.wall and vel[1] > 0.0:
        vel = wp.vec2(vel[0], 0.0)
    gv[i, j] = vel
    gd[i, j] = float(gsum[i, j, 3]) / float(gsum[i, j, 4])


@wp.kernel
def g2p(
    x: wp.array(dtype=wp.vec2),
    v: wp.array(dtype=wp.vec2),
    C: wp.array(dtype=wp.mat22),
    F: wp.array(dtype=wp.mat22),
    lap: wp.array(dtype=float),
    held: wp.array(dtype=wp.int32),
    step: wp.array(dtype=wp.int32),
    g_vel: wp.array(dtype=wp.vec2),
    g_start: wp.array(dtype=float),
    g_dur: wp.array(dtype=float),
    g_release: wp.array(dtype=float),
    g_c0: wp.array(dtype=wp.vec2),
    g_radius: wp.array(dtype=float),
    n_grippers: int,
    k: Constants,
    grid: GridInfo,
    gv: wp.array2d(dtype=wp.vec2),
    gd: wp.array2d(dtype=float),
    ground_n: wp.vec2,
    ground_offset: float,
    ground_on: int,
    flag: wp.array(dtype=wp.int32),
):
    p = wp.tid()
    xp = (x[p] - grid.lo) * grid.inv_dx
    bi = wp.clamp(int(xp[0] - 0.5), 0, grid.nx - 3)
    bj = wp.clamp(int(xp[1] - 0.5), 0, grid.ny - 3)
    fx = xp - wp.vec2(float(bi), float(bj))
    wx = _bspline(fx[0])
    wy = _bspline(fx[1])
    # second derivatives of the quadratic B-spline: +1, -2, +1 (times 1/dx^2)
    dd = wp.vec3(1.0, -2.0, 1.0)
    new_v = wp.vec2(0.0, 0.0)
    B = wp.mat22(0.0, 0.0, 0.0, 0.0)
    lp = float(0.0)
    for i in range(3):
        for j in range(3):
            w = wx[i] * wy[j]
            dpos = (wp.vec2(float(i), float(j)) - fx) * grid.dx
            gvel = gv[bi + i, bj + j]
            new_v = new_v + w * gvel
            B = B + w * wp.outer(gvel, dpos)
            lp = lp + (dd[i] * wy[j] + wx[i] * dd[j]) * gd[bi + i, bj + j]
    Cn = (4.0 * grid.inv_dx * grid.inv_dx) * B
    h = held[p]
    t = float(step[0]) * k.dt
    if h >= 0:
        if t < g_release[h]:
            new_v = _gripper_velocity(h, t, g_vel, g_start, g_dur)
        else:
            h = -1
            held[p] = -1  # let go: free from the next substep, damage included
    xn = x[p] + k.dt * new_v
    if ground_on != 0:
        # the grid stops wool a fraction of a cell early or late; no particle may
        # end up inside the ground itself
        below = wp.dot(ground_n, xn) - ground_offset
        if below < 0.0:
            xn = xn - below * ground_n
            vn = wp.dot(new_v, ground_n)
            if vn < 0.0:
                new_v = new_v - vn * ground_n
    # a stable explicit step never moves wool a whole cell; 3 (bits 1 and 2) so
    # that a blow-up is reported as one even where it also leaves the grid
    if wp.length(xn - x[p]) > grid.dx:
        wp.atomic_max(flag, 0, 3)
    if not (wp.isfinite(xn[0]) and wp.isfinite(xn[1])):
        wp.atomic_max(flag, 0, 3)
        xn = x[p]
    hi = grid.lo + wp.vec2(float(grid.nx - 1), float(grid.ny - 1)) * grid.dx
    if xn[0] < grid.lo[0] or xn[1] < grid.lo[1] or xn[0] > hi[0] or xn[1] > hi[1]:
        wp.atomic_max(flag, 0, 2)
    xn = wp.vec2(wp.clamp(xn[0], grid.lo[0] + grid.dx, hi[0] - grid.dx),
                 wp.clamp(xn[1], grid.lo[1] + grid.dx, hi[1] - grid.dx))
    if h < 0:
        # a gripper that starts later takes hold of the wool under it as it starts;
        # t_next is the time the next substep's grid update computes
        t_next = float(step[0] + 1) * k.dt
        best = float(1.0e30)
        for g in range(n_grippers):
            if g_start[g] > t and g_start[g] <= t_next:
                dist = wp.length(xn - g_c0[g])
                if dist < g_radius[g] and dist < best:
                    best = dist
                    held[p] = g
    x[p] = xn
    v[p] = new_v
    C[p] = Cn
    F[p] = (wp.identity(n=2, dtype=float) + k.dt * Cn) * F[p]
    lap[p] = lp * grid.inv_dx * grid.inv_dx


@wp.kernel
def advance_step(step: wp.array(dtype=wp.int32)):
    # time is step * dt: an integer count does not drift over 10^5 substeps
    step[0] = step[0] + 1
