"""Warp kernels of the 3D AnisoMPM substep (a slab on the rig's table).

The same substep as :mod:`._kernels2d` on a 3x3x3 stencil; the fibre frame of each
particle is a stored rotation ``D = [a, b, c]`` with the fibre ``a`` first.
Grippers are vertical cylinders (only x and y count).  See :mod:`.mpm`.
"""

from __future__ import annotations

import warp as wp

from ._kernel_common import Constants

# forward simulation only: no adjoint kernels (half the compile time)
wp.set_module_options({"enable_backward": False})


@wp.struct
class GridInfo:
    lo: wp.vec3
    dx: float
    inv_dx: float
    nx: int
    ny: int
    nz: int
    wall: int
    ground_slack: float
    scale_m: float
    scale_p: float
    scale_w: float


@wp.func
def _bspline(fx: float):
    return wp.vec3(0.5 * (1.5 - fx) * (1.5 - fx), 0.75 - (fx - 1.0) * (fx - 1.0),
                   0.5 * (fx - 0.5) * (fx - 0.5))


@wp.func
def _gripper_velocity(k: int, t: float, g_vel: wp.array(dtype=wp.vec3),
                      g_start: wp.array(dtype=float), g_dur: wp.array(dtype=float)):
    if t >= g_start[k] and t < g_start[k] + g_dur[k]:
        return g_vel[k]
    return wp.vec3(0.0, 0.0, 0.0)


@wp.func
def _gripper_centre(k: int, t: float, g_c0: wp.array(dtype=wp.vec3), g_vel: wp.array(dtype=wp.vec3),
                    g_start: wp.array(dtype=float), g_dur: wp.array(dtype=float)):
    s = wp.clamp(t - g_start[k], 0.0, g_dur[k])
    return g_c0[k] + g_vel[k] * s


@wp.func
def _qr_stress(F: wp.mat33, D: wp.mat33, kf: float, ks: float, kt: float, lam: float,
               rho_f: float, g: float, gf: float):
    """Kirchhoff stress of the QR-based anisotropic model, 3D (see _kernels2d)."""
    Fh = F * D
    f1 = wp.vec3(Fh[0, 0], Fh[1, 0], Fh[2, 0])
    f2 = wp.vec3(Fh[0, 1], Fh[1, 1], Fh[2, 1])
    f3 = wp.vec3(Fh[0, 2], Fh[1, 2], Fh[2, 2])
    r11 = wp.max(wp.length(f1), 1.0e-12)
    q1 = f1 / r11
    r12 = wp.dot(q1, f2)
    u2 = f2 - r12 * q1
    r22 = wp.max(wp.length(u2), 1.0e-12)
    q2 = u2 / r22
    q3 = wp.cross(q1, q2)
    r13 = wp.dot(q1, f3)
    r23 = wp.dot(q2, f3)
    r33 = wp.dot(q3, f3)  # negative when the particle is inverted
    J = r11 * r22 * r33
    lam_e = lam
    if J >= 1.0:
        lam_e = g * lam
    s = r11 - 1.0
    fibre = kf * gf * (s + rho_f * wp.max(s, 0.0) * wp.max(s, 0.0))
    vol = lam_e * (J - 1.0)
    G11 = fibre + vol * r22 * r33
    G22 = g * kt * (r22 - 1.0) + vol * r11 * r33
    G33 = g * kt * (r33 - 1.0) + vol * r11 * r22
    G12 = g * ks * r12
    G13 = g * ks * r13
    G23 = g * ks * r23
    # K = G R^T with G and R upper triangular; keep K's upper triangle
    K11 = G11 * r11 + G12 * r12 + G13 * r13
    K12 = G12 * r22 + G13 * r23
    K13 = G13 * r33
    K22 = G22 * r22 + G23 * r23
    K23 = G23 * r33
    K33 = G33 * r33
    S = wp.mat33(K11, K12, K13, K12, K22, K23, K13, K23, K33)
    Q = wp.mat33(q1[0], q2[0], q3[0], q1[1], q2[1], q3[1], q1[2], q2[2], q3[2])
    return Q * S * wp.transpose(Q)


@wp.func
def _polar_rotation(F: wp.mat33):
    U = wp.mat33()
    sig = wp.vec3()
    V = wp.mat33()
    wp.svd3(F, U, sig, V)
    R = U * wp.transpose(V)
    if wp.determinant(R) < 0.0:
        U = wp.mat33(U[0, 0], U[0, 1], -U[0, 2], U[1, 0], U[1, 1], -U[1, 2], U[2, 0], U[2, 1], -U[2, 2])
        R = U * wp.transpose(V)
    return R


@wp.func
def _tensile_part(sig: wp.mat33):
    Q = wp.mat33()
    d = wp.vec3()
    wp.eig3(sig, Q, d)
    Dp = wp.mat33(wp.max(d[0], 0.0), 0.0, 0.0, 0.0, wp.max(d[1], 0.0), 0.0, 0.0, 0.0, wp.max(d[2], 0.0))
    return Q * Dp * wp.transpose(Q)


@wp.func
def _contraction(M: wp.mat33):
    c = float(0.0)
    for i in range(3):
        for j in range(3):
            c = c + M[i, j] * M[j, i]
    return c


@wp.kernel
def p2g(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    C: wp.array(dtype=wp.mat33),
    F: wp.array(dtype=wp.mat33),
    fibre: wp.array(dtype=wp.mat33),
    damage: wp.array(dtype=float),
    lap: wp.array(dtype=float),
    drive: wp.array(dtype=float),
    vol0: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    held: wp.array(dtype=wp.int32),
    k: Constants,
    grid: GridInfo,
    gsum: wp.array4d(dtype=wp.int64),
):
    p = wp.tid()
    Fp = F[p]
    D = fibre[p]
    d = damage[p]
    if k.damage_on != 0 and held[p] < 0:
        tau_e = _qr_stress(Fp, D, k.mu, k.mu, k.mu, k.lam, 0.0, 1.0, 1.0)
        J = wp.determinant(Fp)
        if J > 1.0e-6:
            sig_plus = _tensile_part(tau_e / J)
            a0 = wp.vec3(D[0, 0], D[1, 0], D[2, 0])
            a = _polar_rotation(Fp) * a0
            A = wp.identity(n=3, dtype=float) + k.alpha * wp.outer(a, a)
            dtilde = k.zeta * wp.max(_contraction(A * sig_plus) * k.inv_sigc2 - 1.0, 0.0)
            drive[p] = wp.max(drive[p], dtilde)
            diff = (1.0 - d) * dtilde - (d - k.l0sq * lap[p])
            d = wp.min(d + k.dt_over_eta * wp.max(diff, 0.0), 1.0)
            damage[p] = d
    g = (1.0 - d) * (1.0 - d) * (1.0 - k.residual) + k.residual
    gf = 1.0 - k.fibre_deg * (1.0 - g)
    tau = _qr_stress(Fp, D, k.kf, k.ks, k.kt, k.lam, k.rho_f, g, gf)
    Cp = C[p]
    if k.viscosity > 0.0:
        tau = tau + (g * k.viscosity * wp.determinant(Fp)) * (Cp + wp.transpose(Cp))
    m = mass[p]
    affine = (-k.dt * vol0[p] * 4.0 * grid.inv_dx * grid.inv_dx) * tau + m * Cp
    xp = (x[p] - grid.lo) * grid.inv_dx
    bi = wp.clamp(int(xp[0] - 0.5), 0, grid.nx - 3)
    bj = wp.clamp(int(xp[1] - 0.5), 0, grid.ny - 3)
    bk = wp.clamp(int(xp[2] - 0.5), 0, grid.nz - 3)
    fx = xp - wp.vec3(float(bi), float(bj), float(bk))
    wx = _bspline(fx[0])
    wy = _bspline(fx[1])
    wz = _bspline(fx[2])
    mv = m * v[p]
    for i in range(3):
        for j in range(3):
            for l in range(3):
                w = wx[i] * wy[j] * wz[l]
                dpos = (wp.vec3(float(i), float(j), float(l)) - fx) * grid.dx
                mom = w * (mv + affine * dpos)
                wp.atomic_add(gsum, bi + i, bj + j, bk + l, 0, wp.int64(wp.round(mom[0] * grid.scale_p)))
                wp.atomic_add(gsum, bi + i, bj + j, bk + l, 1, wp.int64(wp.round(mom[1] * grid.scale_p)))
                wp.atomic_add(gsum, bi + i, bj + j, bk + l, 2, wp.int64(wp.round(mom[2] * grid.scale_p)))
                wp.atomic_add(gsum, bi + i, bj + j, bk + l, 3, wp.int64(wp.round(w * m * grid.scale_m)))
                wp.atomic_add(gsum, bi + i, bj + j, bk + l, 4, wp.int64(wp.round(w * d * grid.scale_w)))
                wp.atomic_add(gsum, bi + i, bj + j, bk + l, 5, wp.int64(wp.round(w * grid.scale_w)))


@wp.kernel
def grid_update(
    gsum: wp.array4d(dtype=wp.int64),
    step: wp.array(dtype=wp.int32),
    k: Constants,
    grid: GridInfo,
    g_c0: wp.array(dtype=wp.vec3),
    g_vel: wp.array(dtype=wp.vec3),
    g_start: wp.array(dtype=float),
    g_dur: wp.array(dtype=float),
    g_radius: wp.array(dtype=float),
    g_release: wp.array(dtype=float),
    n_grippers: int,
    gravity: wp.vec3,
    ground_n: wp.vec3,
    ground_offset: float,
    ground_on: int,
    gv: wp.array3d(dtype=wp.vec3),
    gd: wp.array3d(dtype=float),
):
    i, j, l = wp.tid()
    mi = gsum[i, j, l, 3]
    if mi <= wp.int64(0):
        gv[i, j, l] = wp.vec3(0.0, 0.0, 0.0)
        gd[i, j, l] = 0.0
        return
    m = float(mi) / grid.scale_m
    vel = wp.vec3(float(gsum[i, j, l, 0]), float(gsum[i, j, l, 1]), float(gsum[i, j, l, 2])) / (grid.scale_p * m)
    vel = vel * k.damping_factor + k.dt * gravity
    xn = grid.lo + wp.vec3(float(i), float(j), float(l)) * grid.dx
    t = float(step[0]) * k.dt
    for g in range(n_grippers):
        if t < g_start[g] or t >= g_release[g]:
            continue
        c = _gripper_centre(g, t, g_c0, g_vel, g_start, g_dur)
        if wp.length(wp.vec2(xn[0] - c[0], xn[1] - c[1])) < g_radius[g]:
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
    if i < grid.wall and vel[0] < 0.0:
        vel = wp.vec3(0.0, vel[1], vel[2])
    if i >= grid.nx - grid.wall and vel[0] > 0.0:
        vel = wp.vec3(0.0, vel[1], vel[2])
    if j < grid.wall and vel[1] < 0.0:
        vel = wp.vec3(vel[0], 0.0, vel[2])
    if j >= grid.ny - grid.wall and vel[1] > 0.0:
        vel = wp.vec3(vel[0], 0.0, vel[2])
    if l < grid.wall and vel[2] < 0.0:
        vel = wp.vec3(vel[0], vel[1], 0.0)
    if l >= grid.nz - grid.wall and vel[2] > 0.0:
        vel = wp.vec3(vel[0], vel[1], 0.0)
    gv[i, j, l] = vel
    gd[i, j, l] = float(gsum[i, j, l, 4]) / float(gsum[i, j, l, 5])


@wp.kernel
def g2p(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    C: wp.array(dtype=wp.mat33),
    F: wp.array(dtype=wp.mat33),
    lap: wp.array(dtype=float),
    held: wp.array(dtype=wp.int32),
    step: wp.array(dtype=wp.int32),
    g_vel: wp.array(dtype=wp.vec3),
    g_start: wp.array(dtype=float),
    g_dur: wp.array(dtype=float),
    g_release: wp.array(dtype=float),
    g_c0: wp.array(dtype=wp.vec3),
    g_radius: wp.array(dtype=float),
    n_grippers: int,
    k: Constants,
    grid: GridInfo,
    gv: wp.array3d(dtype=wp.vec3),
    gd: wp.array3d(dtype=float),
    ground_n: wp.vec3,
    ground_offset: float,
    ground_on: int,
    flag: wp.array(dtype=wp.int32),
):
    p = wp.tid()
    xp = (x[p] - grid.lo) * grid.inv_dx
    bi = wp.clamp(int(xp[0] - 0.5), 0, grid.nx - 3)
    bj = wp.clamp(int(xp[1] - 0.5), 0, grid.ny - 3)
    bk = wp.clamp(int(xp[2] - 0.5), 0, grid.nz - 3)
    fx = xp - wp.vec3(float(bi), float(bj), float(bk))
    wx = _bspline(fx[0])
    wy = _bspline(fx[1])
    wz = _bspline(fx[2])
    dd = wp.vec3(1.0, -2.0, 1.0)
    new_v = wp.vec3(0.0, 0.0, 0.0)
    B = wp.mat33()
    lp = float(0.0)
    for i in range(3):
        for j in range(3):
            for l in range(3):
                w = wx[i] * wy[j] * wz[l]
                dpos = (wp.vec3(float(i), float(j), float(l)) - fx) * grid.dx
                gvel = gv[bi + i, bj + j, bk + l]
                new_v = new_v + w * gvel
                B = B + w * wp.outer(gvel, dpos)
                lap_w = dd[i] * wy[j] * wz[l] + wx[i] * dd[j] * wz[l] + wx[i] * wy[j] * dd[l]
                lp = lp + lap_w * gd[bi + i, bj + j, bk + l]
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
    if not (wp.isfinite(xn[0]) and wp.isfinite(xn[1]) and wp.isfinite(xn[2])):
        wp.atomic_max(flag, 0, 3)
        xn = x[p]
    hi = grid.lo + wp.vec3(float(grid.nx - 1), float(grid.ny - 1), float(grid.nz - 1)) * grid.dx
    if xn[0] < grid.lo[0] or xn[1] < grid.lo[1] or xn[2] < grid.lo[2] or xn[0] > hi[0] or xn[1] > hi[1] or xn[2] > hi[2]:
        wp.atomic_max(flag, 0, 2)
    xn = wp.vec3(wp.clamp(xn[0], grid.lo[0] + grid.dx, hi[0] - grid.dx),
                 wp.clamp(xn[1], grid.lo[1] + grid.dx, hi[1] - grid.dx),
                 wp.clamp(xn[2], grid.lo[2] + grid.dx, hi[2] - grid.dx))
    if h < 0:
        # a gripper that starts later takes hold of the wool under it as it starts;
        # t_next is the time the next substep's grid update computes
        t_next = float(step[0] + 1) * k.dt
        best = float(1.0e30)
        for g in range(n_grippers):
            if g_start[g] > t and g_start[g] <= t_next:
                dist = wp.length(wp.vec2(xn[0] - g_c0[g][0], xn[1] - g_c0[g][1]))
                if dist < g_radius[g] and dist < best:
                    best = dist
                    held[p] = g
    x[p] = xn
    v[p] = new_v
    C[p] = Cn
    F[p] = (wp.identity(n=3, dtype=float) + k.dt * Cn) * F[p]
    lap[p] = lp * grid.inv_dx * grid.inv_dx


@wp.kernel
def advance_step(step: wp.array(dtype=wp.int32)):
    step[0] = step[0] + 1
