"""The Taylor coefficients of the attitude (core.taylor_attitude) by their recurrences, one
function per torque model (a constant body torque in the principal frame, the heavy top in the
body frame or with a diagonal inertia, the gravity gradient along an orbit), for speed: locals,
no dispatch. Each returns the series of omega and p, the order used and the step the series
allows (core.taylor_control's rule). The equations are in core.taylor_attitude's docstring.

Numpy is not used here: on 3-vectors its per-call cost exceeds the arithmetic.
"""
from __future__ import annotations

import math

from .orbit_step import two_body_coefficients
from .principal_frame import apply_T
from .taylor_control import next_term, step_length

MAX_ORDER = 24


def rot_transpose_apply(q, v):
    """R(q)^T v for a unit quaternion q (scalar first): v in the body frame."""
    w, x, y, z = q
    v0, v1, v2 = v
    return ((1.0 - 2.0 * (y * y + z * z)) * v0 + 2.0 * (x * y + w * z) * v1 + 2.0 * (x * z - w * y) * v2,
            2.0 * (x * y - w * z) * v0 + (1.0 - 2.0 * (x * x + z * z)) * v1 + 2.0 * (y * z + w * x) * v2,
            2.0 * (x * z + w * y) * v0 + 2.0 * (y * z - w * x) * v1 + (1.0 - 2.0 * (x * x + y * y)) * v2)


def _scale_w(w, floor):
    return max(abs(w[0]), abs(w[1]), abs(w[2]), floor)


def series_torque_principal(body, w, H):
    """Series of omega and p under a constant body torque, in the principal frame (omega, the
    torque and p's vector part there): I0 w0' = (I1 - I2) w1 w2 + tau0 and cyclic, so order
    k + 1 of omega needs only the Cauchy products of w1 w2, w2 w0, w0 w1."""
    A0, A1, A2 = body._A
    I0, I1, I2 = body._I
    V = body._V
    tau = body.tau if V is None else apply_T(V, body.tau)
    B0, B1, B2 = tau[0] / I0, tau[1] / I1, tau[2] / I2      # the torque: order 0 only
    eps = body.eps
    inv_ws = 1.0 / _scale_w(w, body.omega_floor)
    W = [tuple(w)]
    P = [(1.0, 0.0, 0.0, 0.0)]
    Pn = []                  # P without p_0 = 1 (its products are the rates themselves)
    E = [1.0]                # scaled size of the coefficients of each order (p_0 = 1)
    for k in range(MAX_ORDER):
        a0, a1, a2 = W[k]
        c0, c1, c2 = W[0]
        # the terms j = k: w_k w_0 and p_0 (0, omega_k) = (0, omega_k)
        syz, szx, sxy = a1 * c2, a2 * c0, a0 * c1
        d0, d1, d2, d3 = 0.0, a0, a1, a2
        for (a0, a1, a2), (c0, c1, c2), (s0, s1, s2, s3) in zip(W, reversed(W), reversed(Pn)):
            syz += a1 * c2
            szx += a2 * c0
            sxy += a0 * c1
            d0 -= s1 * a0 + s2 * a1 + s3 * a2
            d1 += s0 * a0 + s2 * a2 - s3 * a1
            d2 += s0 * a1 - s1 * a2 + s3 * a0
            d3 += s0 * a2 + s1 * a1 - s2 * a0
        f = 1.0 / (k + 1)
        n0, n1, n2 = (A0 * syz + B0) * f, (A1 * szx + B1) * f, (A2 * sxy + B2) * f
        B0 = B1 = B2 = 0.0
        W.append((n0, n1, n2))
        g = 0.5 * f
        pk = (d0 * g, d1 * g, d2 * g, d3 * g)
        P.append(pk)
        Pn.append(pk)
        # the size of the new terms at step 1 (scaled), and at the longest step H
        E.append(max(abs(n0) * inv_ws, abs(n1) * inv_ws, abs(n2) * inv_ws,
                     abs(pk[0]), abs(pk[1]), abs(pk[2]), abs(pk[3])))
        if k >= 2 and next_term(E, H) <= eps * H:
            return W, P, k + 1, H
    return W, P, MAX_ORDER, step_length(E, H, eps)


def series_top(body, w, q, H):
    """Series of omega, p and gamma = R^T e_z for the heavy top under gravity and a constant
    body torque: tau = m g L (gamma_2, -gamma_1, 0) + tau_ext."""
    (J00, J01, J02), (J10, J11, J12), (J20, J21, J22) = body.J
    (K00, K01, K02), (K10, K11, K12), (K20, K21, K22) = body.J_inv
    t0, t1, t2 = body.tau
    mgL = body.mgL
    eps = body.eps
    ws = _scale_w(w, body.omega_floor)
    w0, w1, w2 = w
    W = [(w0, w1, w2)]
    Hs = [(J00 * w0 + J01 * w1 + J02 * w2, J10 * w0 + J11 * w1 + J12 * w2,
           J20 * w0 + J21 * w1 + J22 * w2)]
    qw, qx, qy, qz = q
    G = [(2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))]
    P = [(1.0, 0.0, 0.0, 0.0)]
    Pn = []
    E = [1.0]                # scaled size of the coefficients of each order (p_0 = 1)
    for k in range(MAX_ORDER):
        a0, a1, a2 = W[k]
        b0, b1, b2 = Hs[0]
        g0, g1, g2 = G[0]
        c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        # gamma' = gamma x omega: the term j = k (gamma_0 x omega_k)
        y0, y1, y2 = g1 * a2 - g2 * a1, g2 * a0 - g0 * a2, g0 * a1 - g1 * a0
        d0, d1, d2, d3 = 0.0, a0, a1, a2
        for (a0, a1, a2), (b0, b1, b2), (g0, g1, g2), (s0, s1, s2, s3) in zip(
                W, reversed(Hs), reversed(G), reversed(Pn)):
            c0 += a1 * b2 - a2 * b1
            c1 += a2 * b0 - a0 * b2
            c2 += a0 * b1 - a1 * b0
            y0 += g1 * a2 - g2 * a1
            y1 += g2 * a0 - g0 * a2
            y2 += g0 * a1 - g1 * a0
            d0 -= s1 * a0 + s2 * a1 + s3 * a2
            d1 += s0 * a0 + s2 * a2 - s3 * a1
            d2 += s0 * a1 - s1 * a2 + s3 * a0
            d3 += s0 * a2 + s1 * a1 - s2 * a0
        f = 1.0 / (k + 1)
        gk0, gk1, _ = G[k]
        # tau_k - c_k with tau_k = mgL (gamma_2, -gamma_1, 0)_k (+ tau_ext at k = 0)
        e0, e1, e2 = (mgL * gk1 - c0) * f, (-mgL * gk0 - c1) * f, -c2 * f
        if k == 0:
            e0, e1, e2 = e0 + t0, e1 + t1, e2 + t2
        n0 = K00 * e0 + K01 * e1 + K02 * e2
        n1 = K10 * e0 + K11 * e1 + K12 * e2
        n2 = K20 * e0 + K21 * e1 + K22 * e2
        W.append((n0, n1, n2))
        Hs.append((J00 * n0 + J01 * n1 + J02 * n2, J10 * n0 + J11 * n1 + J12 * n2,
                   J20 * n0 + J21 * n1 + J22 * n2))
        G.append((y0 * f, y1 * f, y2 * f))
        g = 0.5 * f
        pk = (d0 * g, d1 * g, d2 * g, d3 * g)
        P.append(pk)
        Pn.append(pk)
        e_last = max(max(abs(n0), abs(n1), abs(n2)) / ws,
                     abs(pk[0]), abs(pk[1]), abs(pk[2]), abs(pk[3]))
        E.append(e_last)
        if k >= 2 and next_term(E, H) <= eps * H:
            return W, P, k + 1, H
    return W, P, MAX_ORDER, step_length(E, H, eps)


def series_top_diagonal(body, w, q, H):
    """series_top for a diagonal J_o (a disk whose principal axes are the body axes, the
    default thin disk): Euler's equations as w0' = A0 w1 w2 + tau0 / I0 and cyclic."""
    A0, A1, A2 = body._A
    I0, I1, I2 = body._I
    t0, t1, t2 = body.tau
    B0, B1, B2 = t0 / I0, t1 / I1, t2 / I2                 # the held torque: order 0 only
    mgL0, mgL1 = body.mgL / I0, body.mgL / I1
    eps = body.eps
    inv_ws = 1.0 / _scale_w(w, body.omega_floor)
    qw, qx, qy, qz = q
    W = [tuple(w)]
    G = [(2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))]
    P = [(1.0, 0.0, 0.0, 0.0)]
    Pn = []
    E = [1.0]
    for k in range(MAX_ORDER):
        a0, a1, a2 = W[k]
        c0, c1, c2 = W[0]
        g0, g1, g2 = G[0]
        syz, szx, sxy = a1 * c2, a2 * c0, a0 * c1
        # gamma' = gamma x omega: the term j = k (gamma_0 x omega_k)
        y0, y1, y2 = g1 * a2 - g2 * a1, g2 * a0 - g0 * a2, g0 * a1 - g1 * a0
        d0, d1, d2, d3 = 0.0, a0, a1, a2
        for (a0, a1, a2), (c0, c1, c2), (g0, g1, g2), (s0, s1, s2, s3) in zip(
                W, reversed(W), reversed(G), reversed(Pn)):
            syz += a1 * c2
            szx += a2 * c0
            sxy += a0 * c1
            y0 += g1 * a2 - g2 * a1
            y1 += g2 * a0 - g0 * a2
            y2 += g0 * a1 - g1 * a0
            d0 -= s1 * a0 + s2 * a1 + s3 * a2
            d1 += s0 * a0 + s2 * a2 - s3 * a1
            d2 += s0 * a1 - s1 * a2 + s3 * a0
            d3 += s0 * a2 + s1 * a1 - s2 * a0
        f = 1.0 / (k + 1)
        gk0, gk1, _ = G[k]
        # tau_k = mgL (gamma_1, -gamma_0, 0)_k (+ tau_ext at k = 0)
        n0 = (A0 * syz + mgL0 * gk1 + B0) * f
        n1 = (A1 * szx - mgL1 * gk0 + B1) * f
        n2 = (A2 * sxy + B2) * f
        B0 = B1 = B2 = 0.0
        W.append((n0, n1, n2))
        G.append((y0 * f, y1 * f, y2 * f))
        g = 0.5 * f
        pk = (d0 * g, d1 * g, d2 * g, d3 * g)
        P.append(pk)
        Pn.append(pk)
        E.append(max(abs(n0) * inv_ws, abs(n1) * inv_ws, abs(n2) * inv_ws,
                     abs(pk[0]), abs(pk[1]), abs(pk[2]), abs(pk[3])))
        if k >= 2 and next_term(E, H) <= eps * H:
            return W, P, k + 1, H
    return W, P, MAX_ORDER, step_length(E, H, eps)


GG_SERIES_DEGREE = 4     # mu/|r|^3 and 3 mu/|r|^5 along the step: (n h)^5 ~ 1e-15 in LEO at 1 s


def orbit_rate(r, v):
    """|r x v| / |r|^2: how fast the direction of r turns."""
    hx = r[1] * v[2] - r[2] * v[1]
    hy = r[2] * v[0] - r[0] * v[2]
    hz = r[0] * v[1] - r[1] * v[0]
    return math.sqrt(hx * hx + hy * hy + hz * hz) / (r[0] * r[0] + r[1] * r[1] + r[2] * r[2])


def _gg_orders(body, w, r, n, H, ws):
    """How many gravity-gradient torque coefficients matter for a step of at most H: the
    smallest m with |J^-1| tau_max H (Om H)^(m+1) / (m+2)! <= eps |omega|, where tau_max =
    3 mu (I_max - I_min) / (2 |r|^3) and Om = 2.5 (|omega| + n) bounds how fast the torque
    turns (it is quadratic in r_b, which turns at |omega| + the orbit's rate n)."""
    rn2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    rn = math.sqrt(rn2)
    wn = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    bound = body._K_norm * 3.0 * body.mu * body._dI / (rn2 * rn) * H
    x = 2.5 * (wn + n) * H
    target = body.eps * H * ws * 0.1      # the bound is already ~10x above the torque
    term = bound
    for m in range(MAX_ORDER + 1):
        term *= x / (m + 2)
        if term <= target:
            return m
    return MAX_ORDER


def _inverse_powers(r, v, mu, a_ext, degree):
    """The series of mu/|r|^3 and 3 mu/|r|^5 along the two-body motion from (r, v) to the given
    degree: for degrees 1 and 2 (a 1 ms step) from s = |r|^2, s1 = 2 r.v, s2 = v.v + r.r''
    directly (the power rule m s0 w_m = sum_j (alpha j - (m - j)) s_j w_(m-j) written out), else
    from two_body_coefficients."""
    if degree > 2:
        _, (g_s, k_s) = two_body_coefficients(r, v, mu, a_ext, degree, (-1.5, -2.5))
        return [mu * x for x in g_s], [3.0 * mu * x for x in k_s]
    x0, x1, x2 = r
    v0, v1, v2 = v
    s0 = x0 * x0 + x1 * x1 + x2 * x2
    s1 = 2.0 * (x0 * v0 + x1 * v1 + x2 * v2)
    rn = math.sqrt(s0)
    g0 = mu / (s0 * rn)                 # mu s^-3/2
    k0 = 3.0 * g0 / s0                  # 3 mu s^-5/2
    g1, k1 = -1.5 * g0 * s1 / s0, -2.5 * k0 * s1 / s0
    if degree == 1:
        return [g0, g1], [k0, k1]
    ax, ay, az = a_ext
    # r2 = (-mu r/|r|^3 + a)/2: s2 = v.v + 2 r.r2
    s2 = (v0 * v0 + v1 * v1 + v2 * v2) - g0 * s0 + (x0 * ax + x1 * ay + x2 * az)
    g2 = ((-1.5 - 1.0) * s1 * g1 + 2.0 * -1.5 * s2 * g0) / (2.0 * s0)
    k2 = ((-2.5 - 1.0) * s1 * k1 + 2.0 * -2.5 * s2 * k0) / (2.0 * s0)
    return [g0, g1, g2], [k0, k1, k2]


def series_gravity_gradient(body, w, q, r, v, H):
    """Series of omega and p under a constant body torque plus the gravity gradient, with the
    body-frame orbit r_b, v_b integrated along (see the module docstring); all in the principal
    frame (w given there), where the torque's components are 3 mu/|r|^5 (I2 - I1) r1 r2 and
    cyclic, so each order needs the Cauchy products of r1 r2, r2 r0, r0 r1."""
    A0, A1, A2 = body._A
    I0, I1, I2 = body._I
    V = body._V
    tau = body.tau if V is None else apply_T(V, body.tau)
    B0, B1, B2 = tau[0] / I0, tau[1] / I1, tau[2] / I2     # the held torque: order 0 only
    eps = body.eps
    inv_ws = 1.0 / _scale_w(w, body.omega_floor)
    mu = body.mu              # (q: the principal frame's attitude, so r_b below is there too)
    ax, ay, az = body.a_ext
    # mu/|r|^3 and 3 mu/|r|^5 are series of degree GG_SERIES_DEGREE in time: they hold to
    # (n h)^5 ~ 1e-15 of the torque for steps up to 1e-3 / n (15 min in LEO)
    n = body._orbit_rate = orbit_rate(r, v)
    H = min(H, 1e-3 / max(n, 1e-300))
    m_gg = _gg_orders(body, w, r, n, H, 1.0 / inv_ws)
    # the torque's coefficients stop at m_gg, so its series need no higher degree (1-2 at 1 ms)
    g_s, k_s = _inverse_powers(r, v, mu, body.a_ext, max(1, min(GG_SERIES_DEGREE, m_gg)))
    RB = [rot_transpose_apply(q, r)]
    VB = [rot_transpose_apply(q, v)]
    FB = [rot_transpose_apply(q, body.a_ext)] if (ax or ay or az) else None
    C = []                   # (r1 r2, r2 r0, r0 r1)_k: the Cauchy products of the torque
    W = [tuple(w)]
    P = [(1.0, 0.0, 0.0, 0.0)]
    Pn = []
    E = [1.0]                # scaled size of the coefficients of each order (p_0 = 1)
    for k in range(MAX_ORDER):
        tg0 = tg1 = tg2 = 0.0
        if k <= m_gg:
            # gravity-gradient torque coefficient k: 3 mu/|r|^5 (series) times r_b x J r_b
            s12 = s20 = s01 = 0.0
            for (a0, a1, a2), (b0, b1, b2) in zip(RB, reversed(RB)):
                s12 += a1 * b2
                s20 += a2 * b0
                s01 += a0 * b1
            C.append((s12, s20, s01))
            for kj, (c0, c1, c2) in zip(k_s, reversed(C)):
                tg0 += kj * c0
                tg1 += kj * c1
                tg2 += kj * c2
        a0, a1, a2 = W[k]
        c0, c1, c2 = W[0]
        syz, szx, sxy = a1 * c2, a2 * c0, a0 * c1
        d0, d1, d2, d3 = 0.0, a0, a1, a2
        for (a0, a1, a2), (c0, c1, c2), (s0, s1, s2, s3) in zip(W, reversed(W), reversed(Pn)):
            syz += a1 * c2
            szx += a2 * c0
            sxy += a0 * c1
            d0 -= s1 * a0 + s2 * a1 + s3 * a2
            d1 += s0 * a0 + s2 * a2 - s3 * a1
            d2 += s0 * a1 - s1 * a2 + s3 * a0
            d3 += s0 * a2 + s1 * a1 - s2 * a0
        f = 1.0 / (k + 1)
        # (I1 - I2) / I0 (w1 w2) from the body's own motion, (I2 - I1) / I0 (r1 r2) 3 mu/|r|^5 from
        # the gravity gradient, and cyclic
        n0 = (A0 * (syz - tg0) + B0) * f
        n1 = (A1 * (szx - tg1) + B1) * f
        n2 = (A2 * (sxy - tg2) + B2) * f
        B0 = B1 = B2 = 0.0
        W.append((n0, n1, n2))
        g = 0.5 * f
        pk = (d0 * g, d1 * g, d2 * g, d3 * g)
        P.append(pk)
        Pn.append(pk)
        if k < m_gg:
            # the body-frame orbit, coefficient k + 1 (it needs omega up to k):
            # r_b' = r_b x omega + v_b,  v_b' = v_b x omega - (mu/|r|^3) r_b (+ R^T a_ext)
            u0, u1, u2 = VB[k]
            z0 = z1 = z2 = 0.0
            for (a0, a1, a2), (b0, b1, b2), (s0, s1, s2) in zip(RB, reversed(W[: k + 1]), VB):
                u0 += a1 * b2 - a2 * b1
                u1 += a2 * b0 - a0 * b2
                u2 += a0 * b1 - a1 * b0
                z0 += s1 * b2 - s2 * b1
                z1 += s2 * b0 - s0 * b2
                z2 += s0 * b1 - s1 * b0
            for gj, (a0, a1, a2) in zip(g_s, reversed(RB)):
                z0 -= gj * a0
                z1 -= gj * a1
                z2 -= gj * a2
            if FB is not None:
                s0, s1, s2 = FB[k]
                z0, z1, z2 = z0 + s0, z1 + s1, z2 + s2
                y0 = y1 = y2 = 0.0
                for (a0, a1, a2), (b0, b1, b2) in zip(FB, reversed(W[: k + 1])):
                    y0 += a1 * b2 - a2 * b1
                    y1 += a2 * b0 - a0 * b2
                    y2 += a0 * b1 - a1 * b0
                FB.append((y0 * f, y1 * f, y2 * f))
            RB.append((u0 * f, u1 * f, u2 * f))
            VB.append((z0 * f, z1 * f, z2 * f))
        E.append(max(abs(n0) * inv_ws, abs(n1) * inv_ws, abs(n2) * inv_ws,
                     abs(pk[0]), abs(pk[1]), abs(pk[2]), abs(pk[3])))
        if k >= 2 and next_term(E, H) <= eps * H:
            return W, P, k + 1, H
    return W, P, MAX_ORDER, step_length(E, H, eps)
