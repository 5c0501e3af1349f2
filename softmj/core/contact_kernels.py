"""The contact solve's compiled loops over contacts (numba, cached on disk), each the twin of a
plain version that the tests compare it with.

The contact problems of a co-simulation are small (tens of contacts) and solved every step
in one or two Newton steps, so vectorized numpy spends its time in per-call overhead: a
numpy Newton step makes about a hundred calls of a few microseconds each, several times
the work itself (the bundled 5x5x5 grasp-lift demo ran 2.5x slower per step with the whole
solve in numpy; the numpy Newton system of 27 contacts takes 180 us, compiled 9 us). The
per-contact work of a solve is therefore compiled here, as plain
loops over contacts with array arguments: the contact frames and the Delassus operator in
them, each contact's status, the Newton system of the contacts not separated
(`newton_system`) and the step's update, the projection on the friction cones and the
natural-map residual; their numpy twins are in `softmj.core.contact_law`. The linear algebra
(`softmj.core.dense`) and the solvers' logic (`softmj.core.delassus`) stay in numpy and scipy.

The projected Gauss-Seidel sweep (`pgs_sweep`) is sequential by nature (each contact sees the
forces its predecessors just set): in Python a sweep over a hundred contacts costs
milliseconds and a fallback solve takes hundreds of sweeps. It is compiled from its plain
Python source, `pgs_sweep_python`, its twin.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from softmj.core.contact_law import SEPARATED, SLIDING, STICKING

#: Columns of the per-contact PGS constants (`softmj.core.delassus.sweep_constants`).
CP0, CP1, I00, I01, I11, A00, A01, A11, L0, L1, V00, V01, V10, V11 = range(14)


@numba.njit(cache=True)
def contact_frames(normal: np.ndarray) -> np.ndarray:
    """`softmj.core.contact_law.contact_frames`, compiled."""
    c, dim = normal.shape
    frames = np.empty((c, dim, dim))
    for i in range(c):
        x, y = normal[i, 0], normal[i, 1]
        for a in range(dim):  # element by element: a row assignment compiles its shape check
            frames[i, 0, a] = normal[i, a]
        if dim == 2:
            frames[i, 1, 0], frames[i, 1, 1] = -y, x
            continue
        z = normal[i, 2]
        ax, ay, az = abs(x), abs(y), abs(z)
        if ax <= ay and ax <= az:  # n x e_0
            t0, t1, t2 = 0.0, z, -y
        elif ay <= az:  # n x e_1
            t0, t1, t2 = -z, 0.0, x
        else:  # n x e_2
            t0, t1, t2 = y, -x, 0.0
        length = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        t0, t1, t2 = t0 / length, t1 / length, t2 / length
        frames[i, 1, 0], frames[i, 1, 1], frames[i, 1, 2] = t0, t1, t2
        frames[i, 2, 0] = y * t2 - z * t1
        frames[i, 2, 1] = z * t0 - x * t2
        frames[i, 2, 2] = x * t1 - y * t0
    return frames


#: W in C order, read-only or not (the integrator's cached blocks are read-only), and frames
#: of any layout: one signature, compiled once.
_LOCAL_DELASSUS = numba.float64[:, ::1](
    numba.types.Array(numba.float64, 2, "C", readonly=True), numba.float64[:, :, :]
)


@numba.njit(_LOCAL_DELASSUS, cache=True)
def local_delassus(W: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """`softmj.core.contact_law.local_delassus`, compiled: row by row, the combination
    frames[i, a] . W[i rows] into one k-long buffer (a contiguous loop), then each block of
    that row turned by frames[j] (no k x k intermediate). W must be in C order."""
    c, d = frames.shape[0], frames.shape[1]
    k = c * d
    Wl = np.empty((k, k))
    left = np.empty(k)
    for i in range(c):
        s = i * d
        for a in range(d):
            out = Wl[s + a]
            if d == 2:
                f0, f1 = frames[i, a, 0], frames[i, a, 1]
                r0, r1 = W[s], W[s + 1]
                for column in range(k):
                    left[column] = f0 * r0[column] + f1 * r1[column]
                for j in range(c):
                    t = j * d
                    x, y = left[t], left[t + 1]
                    out[t] = x * frames[j, 0, 0] + y * frames[j, 0, 1]
                    out[t + 1] = x * frames[j, 1, 0] + y * frames[j, 1, 1]
            else:
                f0, f1, f2 = frames[i, a, 0], frames[i, a, 1], frames[i, a, 2]
                r0, r1, r2 = W[s], W[s + 1], W[s + 2]
                for column in range(k):
                    left[column] = f0 * r0[column] + f1 * r1[column] + f2 * r2[column]
                for j in range(c):
                    t = j * d
                    x, y, z = left[t], left[t + 1], left[t + 2]
                    for b in range(3):
                        out[t + b] = x * frames[j, b, 0] + y * frames[j, b, 1] + z * frames[j, b, 2]
    return Wl


@numba.njit(cache=True)
def statuses(
    p: np.ndarray,
    y: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
) -> np.ndarray:
    """`softmj.core.contact_law.statuses`, compiled."""
    c, d = p.shape
    out = np.empty(c, np.int64)
    for i in range(c):
        zn = p[i, 0] - (y[i, 0] + rate[i]) / wnn[i]
        if not zn > 0.0:
            out[i] = SEPARATED
            continue
        radius = mu[i] * zn
        t0 = p[i, 1] - y[i, 1] / alpha[i]
        norm = abs(t0) if d == 2 else math.hypot(t0, p[i, 2] - y[i, 2] / alpha[i])
        out[i] = SLIDING if radius <= 0.0 or norm > radius else STICKING
    return out


@numba.njit(cache=True)
def residual(
    p: np.ndarray,
    y: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
) -> np.ndarray:
    """`softmj.core.contact_law.residual`, compiled."""
    c, d = p.shape
    out = np.empty(c)
    for i in range(c):
        normal = min(wnn[i] * p[i, 0], y[i, 0] + rate[i])
        z0 = p[i, 1] - y[i, 1] / alpha[i]
        z1 = 0.0 if d == 2 else p[i, 2] - y[i, 2] / alpha[i]
        norm = math.hypot(z0, z1)
        shrink = min(mu[i] * p[i, 0] / (norm if norm > 0.0 else 1.0), 1.0)
        tangential = math.hypot(p[i, 1] - z0 * shrink, 0.0 if d == 2 else p[i, 2] - z1 * shrink)
        out[i] = math.hypot(normal, alpha[i] * tangential)
    return out


@numba.njit(cache=True)
def project(p: np.ndarray, mu: np.ndarray) -> bool:
    """`softmj.core.contact_law.project`, compiled."""
    c, d = p.shape
    inside = True
    for i in range(c):
        radius = mu[i] * p[i, 0]
        norm = abs(p[i, 1]) if d == 2 else math.hypot(p[i, 1], p[i, 2])
        if radius < 0.0 or norm > radius:
            inside = False
            break
    if inside:
        return False
    for i in range(c):
        radius = max(mu[i] * p[i, 0], 0.0)
        p[i, 0] = max(p[i, 0], 0.0)
        norm = abs(p[i, 1]) if d == 2 else math.hypot(p[i, 1], p[i, 2])
        if norm > radius:
            for a in range(1, d):
                p[i, a] *= radius / norm
    return True


@numba.njit(cache=True)
def _sliding_row(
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
    """Row i d + a (a >= 1) of sliding contact i into row (k,); returns its equation's value
    (`softmj.core.contact_law.newton_system`: p_t - radius direction, linearized)."""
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
    direction0, direction1 = zt0 / safe * on, zt1 / safe * on
    bent = radius / safe if n > 0.0 else 0.0
    mine = direction0 if a == 1 else direction1  # direction[t], t = a - 1
    # bend = bent (I - direction direction^T), row t
    bend0 = bent * ((1.0 if a == 1 else 0.0) - mine * direction0)
    bend1 = bent * ((1.0 if a == 2 else 0.0) - mine * direction1)
    normal = mine * (mu / wnn)
    b0, b1 = bend0 / alpha, bend1 / alpha
    for j in range(k):
        row[j] = normal * Wl[s, j] + (b0 * Wl[s + 1, j] + b1 * Wl[s + 2, j])
    row[s] -= mu * mine
    row[s + 1] += (1.0 if a == 1 else 0.0) - bend0
    row[s + 2] += (1.0 if a == 2 else 0.0) - bend1
    return p[i, a] - radius * mine


def newton_system(
    Wl: np.ndarray,
    y: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
    p: np.ndarray,
    status: np.ndarray,
    redundant: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """`softmj.core.contact_law.newton_system`, compiled: two kernels, the 2D system with
    sliding contacts eliminated apart (a 3D simulation never compiles it)."""
    symmetric = not (status == SLIDING).any()
    if p.shape[1] == 2 and not symmetric and not redundant:
        return (*_planar_system(Wl, y, rate, mu, alpha, p, status), symmetric)
    return (*_full_system(Wl, y, rate, mu, wnn, alpha, p, status), symmetric)


@numba.njit(cache=True)
def _separated(p: np.ndarray, status: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The contacts not separated (n,) and, if a separated one has a force (moved to p = 0
    exactly), the separated contacts' unknowns (rows of p.ravel()), else none."""
    c, d = p.shape
    n_on, loaded = 0, False
    for i in range(c):
        if status[i] != SEPARATED:
            n_on += 1
        else:
            for a in range(d):
                loaded = loaded or p[i, a] != 0.0
    on = np.empty(n_on, np.int64)
    dropped = np.empty((c - n_on) * d if loaded else 0, np.int64)
    q = r = 0
    for i in range(c):
        if status[i] != SEPARATED:
            on[q] = i
            q += 1
        elif loaded:
            for a in range(d):
                dropped[r] = i * d + a
                r += 1
    return on, dropped


@numba.njit(cache=True)
def _planar_system(
    Wl: np.ndarray,
    y: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    alpha: np.ndarray,
    p: np.ndarray,
    status: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`newton_system` in 2D with each sliding contact's tangential unknown folded into its
    normal one."""
    c = p.shape[0]
    on, dropped = _separated(p, status)
    flat_p, flat_y = p.ravel(), y.ravel()
    slope = np.zeros(c)
    n_on = on.size
    columns = np.empty(2 * n_on, np.int64)
    fold = np.zeros(2 * n_on)
    key = np.empty(2 * n_on, np.int64)
    shift = np.zeros(c)  # p_t - mu s p_n of the sliding ones
    m = 0
    for i in on:
        columns[m] = 2 * i
        if status[i] == SLIDING:
            zt = p[i, 1] - y[i, 1] / alpha[i]
            sign = 1.0 if zt > 0.0 else (-1.0 if zt < 0.0 else 0.0)
            slope[i] = fold[m] = mu[i] * sign
            shift[i] = p[i, 1] - slope[i] * p[i, 0]
            key[m] = -(4 * i + 3)
            m += 1
        else:
            columns[m + 1] = 2 * i + 1
            key[m], key[m + 1] = -(4 * i + 1), -(4 * i + 2)
            m += 2
    A = np.empty((m, m))
    rhs = np.empty(m)
    for r in range(m):
        g = columns[r]
        source = Wl[g]
        value = flat_y[g] + rate[g // 2] if g % 2 == 0 else flat_y[g]
        for j in dropped:
            value -= source[j] * flat_p[j]
        for q in on:
            if status[q] == SLIDING:
                value -= source[2 * q + 1] * shift[q]
        for jj in range(m):
            column = columns[jj]
            A[r, jj] = source[column] + (fold[jj] * source[column + 1] if fold[jj] else 0.0)
        rhs[r] = value
    return A, rhs, columns[:m], key[:m], slope


@numba.njit(cache=True)
def _full_system(
    Wl: np.ndarray,
    y: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
    p: np.ndarray,
    status: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`newton_system` with every unknown of the contacts not separated."""
    c, d = p.shape
    k = c * d
    on, dropped = _separated(p, status)
    flat_p, flat_y = p.ravel(), y.ravel()
    n_on = on.size
    m = n_on * d
    columns = np.empty(m, np.int64)
    key = np.empty(m, np.int64)
    for q in range(n_on):
        for a in range(d):
            columns[q * d + a] = on[q] * d + a
            key[q * d + a] = 2 * on[q] + (status[on[q]] == SLIDING)
    A = np.empty((m, m))
    rhs = np.empty(m)
    row = np.empty(k)
    zn = zt0 = zt1 = 0.0
    for q in range(n_on):
        i = on[q]
        if status[i] == SLIDING:
            zn = p[i, 0] - (y[i, 0] + rate[i]) / wnn[i]
            zt0 = p[i, 1] - y[i, 1] / alpha[i]
            zt1 = p[i, 2] - y[i, 2] / alpha[i] if d == 3 else 0.0
        for a in range(d):
            r = q * d + a
            g = i * d + a
            if a > 0 and status[i] == SLIDING:
                value = _sliding_row(
                    Wl, mu[i], wnn[i], alpha[i], p, i, a, zt0, zt1, mu[i] * zn, row
                )
                source = row
            else:  # a normal row (y_n + rate = 0) or a sticking one (y_t = 0)
                source = Wl[g]
                value = flat_y[g] + rate[i] if a == 0 else flat_y[g]
            for jj in range(m):
                A[r, jj] = source[columns[jj]]
            for j in dropped:
                value -= source[j] * flat_p[j]
            rhs[r] = value
    return A, rhs, columns, key, np.zeros(c)


@numba.njit(cache=True)
def newton_update(
    Wl: np.ndarray,
    y0: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
    p: np.ndarray,
    step: np.ndarray,
    columns: np.ndarray,
    slope: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """`softmj.core.contact_law.newton_update`, compiled."""
    c, d = p.shape
    new = np.zeros((c, d))
    flat_new, flat_p = new.ravel(), p.ravel()
    for r in range(columns.size):
        flat_new[columns[r]] = flat_p[columns[r]] - step[r]
    if d == 2:
        for i in range(c):
            new[i, 1] += slope[i] * new[i, 0]
    y = _velocity(Wl, y0, new)
    projected = new.copy()
    projected_y = _velocity(Wl, y0, projected) if project(projected, mu) else y
    residuals = residual(projected, projected_y, rate, mu, wnn, alpha)
    largest = 0.0
    for value in residuals:  # the largest, or NaN as np.max
        if math.isnan(value):
            return new, y, projected, projected_y, value
        largest = max(largest, value)
    return new, y, projected, projected_y, largest


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def _velocity(Wl: np.ndarray, y0: np.ndarray, p: np.ndarray) -> np.ndarray:
    """y0 + Wl p, shape (c, d) (`softmj.core.contact_law.velocity`; the row sums
    reassociated, so vectorized)."""
    flat_p = p.ravel()
    y = np.empty_like(y0)
    flat_y, flat_y0 = y.ravel(), y0.ravel()
    for r in range(Wl.shape[0]):
        total = 0.0
        for j in range(Wl.shape[1]):
            total += Wl[r, j] * flat_p[j]
        flat_y[r] = flat_y0[r] + total
    return y


def pgs_sweep_python(
    WlT: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    constants: np.ndarray,
    p: np.ndarray,
    y: np.ndarray,
) -> None:
    """One Gauss-Seidel sweep over the contacts, updating p and y (c, d) in place: each
    contact's normal force, then its tangential force minimizing the local quadratic in its
    friction disk (`softmj.core.delassus.sweep_constants`). WlT is Wl transposed (C order),
    for contiguous columns of Wl; y must be C-contiguous. Plain Python: `pgs_sweep` is this
    compiled.

    Outside the disk the minimizer lies on its boundary: in the eigenbasis of the quadratic,
    (diag(l) + g I) x = -q with g >= 0 and |x| = radius; Newton on 1/|x(g)| - 1/radius,
    which is concave and increasing in g, converges monotonically from g = 0.
    """
    c, d = p.shape
    k = c * d
    flat_y = y.ravel()  # a view: y is C-contiguous
    step = np.empty(d)
    for i in range(c):
        s = i * d
        con = constants[i]
        pn_new = max(0.0, p[i, 0] - (y[i, 0] + rate[i]) / wnn[i])
        dpn = pn_new - p[i, 0]
        radius = mu[i] * pn_new
        step[0] = dpn
        if d == 2:
            trial = p[i, 1] - con[I00] * (y[i, 1] + con[CP0] * dpn)
            step[1] = min(max(trial, -radius), radius) - p[i, 1]
        else:
            yt0, yt1 = y[i, 1] + con[CP0] * dpn, y[i, 2] + con[CP1] * dpn
            x0 = p[i, 1] - (con[I00] * yt0 + con[I01] * yt1)
            x1 = p[i, 2] - (con[I01] * yt0 + con[I11] * yt1)
            if x0 * x0 + x1 * x1 > radius * radius:
                if radius <= 0.0:
                    x0 = x1 = 0.0
                else:
                    # Gradient at x = 0 of the local quadratic, in the eigenbasis of its matrix.
                    q0 = yt0 - (con[A00] * p[i, 1] + con[A01] * p[i, 2])
                    q1 = yt1 - (con[A01] * p[i, 1] + con[A11] * p[i, 2])
                    v00, v01, v10, v11 = con[V00], con[V01], con[V10], con[V11]
                    l0, l1 = con[L0], con[L1]
                    c0, c1 = v00 * q0 + v10 * q1, v01 * q0 + v11 * q1
                    g = e0 = e1 = norm = 0.0
                    for _ in range(60):
                        e0, e1 = -c0 / (l0 + g), -c1 / (l1 + g)
                        norm = math.hypot(e0, e1)
                        if abs(norm - radius) <= 1e-15 * radius:
                            break
                        slope = (c0**2 / (l0 + g) ** 3 + c1**2 / (l1 + g) ** 3) / norm**3
                        g += (1.0 / radius - 1.0 / norm) / slope
                    e0, e1 = e0 * (radius / norm), e1 * (radius / norm)
                    x0, x1 = v00 * e0 + v01 * e1, v10 * e0 + v11 * e1
            step[1], step[2] = x0 - p[i, 1], x1 - p[i, 2]
        # y += Wl[:, s : s + d] step, from the rows of Wl^T
        if d == 2:
            for j in range(k):
                flat_y[j] += WlT[s, j] * step[0] + WlT[s + 1, j] * step[1]
        else:
            for j in range(k):
                flat_y[j] += WlT[s, j] * step[0] + WlT[s + 1, j] * step[1] + WlT[s + 2, j] * step[2]
        for a in range(d):
            p[i, a] += step[a]


#: `pgs_sweep_python` compiled (the same source).
pgs_sweep = numba.njit(cache=True)(pgs_sweep_python)
