"""Signorini and Coulomb in contact frames: the natural-map residual, the projection on the
friction cones, each contact's status and its row of the Newton matrix.

A contact's force p and relative velocity y are given in its frame (n, t1, t2) (or (n, t)
in 2D), shape (c, d); its end-of-step gap rate is y_n + rate. The conditions
(`softmj.core.contact`) hold when the natural map vanishes: per contact, in velocity units,

    min(wnn p_n, y_n + rate)   and   alpha |p_t - proj(p_t - y_t / alpha)|,

proj onto the disk of radius mu p_n (`residual`; wnn and alpha are per-contact compliances
that scale forces into velocities). Its Newton linearization depends on each contact's
status, read from the augmented forces (`status`): separated, sticking, or sliding along a
direction (`jacobian_row`). The solvers that use these are in `softmj.core.delassus`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: A contact's status in a Newton step (`status`); UNKNOWN asks for the augmented test.
UNKNOWN, SEPARATED, STICKING, SLIDING = -1, 0, 1, 2


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def velocity(Wl: np.ndarray, y0: np.ndarray, p: np.ndarray) -> np.ndarray:
    """y0 + Wl p, shape (c, d) (the row sums reassociated, so vectorized)."""
    flat_p = p.ravel()
    y = np.empty_like(y0)
    flat_y, flat_y0 = y.ravel(), y0.ravel()
    for r in range(Wl.shape[0]):
        total = 0.0
        for j in range(Wl.shape[1]):
            total += Wl[r, j] * flat_p[j]
        flat_y[r] = flat_y0[r] + total
    return y


@numba.njit(cache=True)
def tangent_norm(x: np.ndarray, i: int) -> float:
    """|x[i, 1:]|."""
    return abs(x[i, 1]) if x.shape[1] == 2 else math.hypot(x[i, 1], x[i, 2])


@numba.njit(cache=True)
def residual(
    p: np.ndarray,
    y: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
    out: np.ndarray,
) -> float:
    """Natural-map residual of each contact [m/s] into out (c,); returns their largest.

    min(wnn p_n, y_n + rate) and alpha |p_t - proj(z)| with z = p_t - y_t/alpha projected on
    the disk of radius mu p_n (on the far side when p_n < 0).
    """
    c, d = p.shape
    largest = 0.0
    for i in range(c):
        normal = min(wnn[i] * p[i, 0], y[i, 0] + rate[i])
        z0 = p[i, 1] - y[i, 1] / alpha[i]
        if d == 2:
            z1 = 0.0
            norm = abs(z0)
        else:
            z1 = p[i, 2] - y[i, 2] / alpha[i]
            norm = math.hypot(z0, z1)
        shrink = min(mu[i] * p[i, 0] / (norm if norm > 0.0 else 1.0), 1.0)
        e0 = p[i, 1] - z0 * shrink
        if d == 2:
            tangential = abs(e0)
        else:
            tangential = math.hypot(e0, p[i, 2] - z1 * shrink)
        out[i] = math.hypot(normal, alpha[i] * tangential)
        if out[i] > largest or math.isnan(out[i]):  # the largest, or NaN as np.max
            largest = out[i]
    return largest


@numba.njit(cache=True)
def project(p: np.ndarray, mu: np.ndarray) -> bool:
    """Put forces p (c, d) into their friction cones, in place; False if already inside."""
    c, d = p.shape
    inside = True
    for i in range(c):
        radius = mu[i] * p[i, 0]
        if radius < 0.0 or tangent_norm(p, i) > radius:
            inside = False
            break
    if inside:
        return False
    for i in range(c):
        radius = max(mu[i] * p[i, 0], 0.0)
        p[i, 0] = max(p[i, 0], 0.0)
        norm = tangent_norm(p, i)
        if norm > radius:
            factor = radius / norm
            for a in range(1, d):
                p[i, a] *= factor
    return True


@numba.njit(cache=True)
def jacobian_row(
    Wl: np.ndarray,
    mu: float,
    wnn: float,
    alpha: float,
    p: np.ndarray,
    i: int,
    a: int,
    zt0: float,
    zt1: float,
    radius: float,
    row: np.ndarray,
) -> float:
    """Row i d + a (a >= 1) of a sliding contact i into row (k,); returns its equation value.

    The linearization of p_t - radius direction, direction = zt/|zt|, with zn and zt affine
    in p through Wl (radius = mu zn); in 3D it has the bending term of the direction.
    """
    k = Wl.shape[0]
    d = p.shape[1]
    s = i * d
    if d == 2:  # direction = +-1: no bending term
        sign = 1.0 if zt0 > 0.0 else (-1.0 if zt0 < 0.0 else 0.0)
        coefficient = sign * mu / wnn
        for j in range(k):
            row[j] = coefficient * Wl[s, j]
        row[s] -= mu * sign
        row[s + 1] += 1.0
        return p[i, 1] - radius * sign
    n = math.hypot(zt0, zt1)
    safe = n if n > 0.0 else 1.0
    on = 1.0 if n > 0.0 else 0.0
    direction = (zt0 / safe * on, zt1 / safe * on)
    bent = radius / safe if n > 0.0 else 0.0
    t = a - 1
    # bend = bent (I - direction direction^T), row t
    bend0 = bent * ((1.0 if t == 0 else 0.0) - direction[t] * direction[0])
    bend1 = bent * ((1.0 if t == 1 else 0.0) - direction[t] * direction[1])
    normal = direction[t] * (mu / wnn)
    b0, b1 = bend0 / alpha, bend1 / alpha
    for j in range(k):
        row[j] = normal * Wl[s, j] + (b0 * Wl[s + 1, j] + b1 * Wl[s + 2, j])
    row[s] -= mu * direction[t]
    row[s + 1] += (1.0 if t == 0 else 0.0) - bend0
    row[s + 2] += (1.0 if t == 1 else 0.0) - bend1
    return p[i, a] - radius * direction[t]


@numba.njit(cache=True)
def status(
    p: np.ndarray,
    y: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
    i: int,
) -> int:
    """Contact i's status at forces p and velocities y, by the augmented forces
    zn = p_n - (y_n + rate)/wnn and zt = p_t - y_t/alpha: SEPARATED if zn <= 0, else
    STICKING if |zt| <= mu zn, SLIDING otherwise (along zt/|zt|)."""
    zn = p[i, 0] - (y[i, 0] + rate[i]) / wnn[i]
    if not zn > 0.0:
        return SEPARATED
    radius = mu[i] * zn
    t0 = p[i, 1] - y[i, 1] / alpha[i]
    if p.shape[1] == 2:
        norm = abs(t0)
    else:
        norm = math.hypot(t0, p[i, 2] - y[i, 2] / alpha[i])
    return SLIDING if radius <= 0.0 or norm > radius else STICKING
