"""Signorini and Coulomb in contact frames: the natural-map residual, the projection on the
friction cones, each contact's status and the Newton system of a step.

A contact's force p and relative velocity y are given in its frame (n, t1, t2) (or (n, t)
in 2D), shape (c, d); its end-of-step gap rate is y_n + rate. The conditions
(`softmj.core.contact`) hold when the natural map vanishes: per contact, in velocity units,

    min(wnn p_n, y_n + rate)   and   alpha |p_t - proj(p_t - y_t / alpha)|,

proj onto the disk of radius mu p_n (`residual`; wnn and alpha are per-contact compliances
that scale forces into velocities). The frames are `contact_frames`, the Delassus operator
in them `local_delassus`. Its Newton linearization depends on each contact's
status, read from the augmented forces (`statuses`): separated, sticking, or sliding along a
direction (`newton_system`). Every function works on all contacts at once (numpy); the
solvers (`softmj.core.delassus`) run their compiled twins (`softmj.core.contact_kernels`),
which the tests compare with these.
"""

from __future__ import annotations

import numpy as np

#: A contact's status in a Newton step (`statuses`); UNKNOWN asks for the augmented test.
UNKNOWN, SEPARATED, STICKING, SLIDING = -1, 0, 1, 2


def contact_frames(normal: np.ndarray) -> np.ndarray:
    """Orthonormal frames with rows (n, t) in 2D or (n, t1, t2) in 3D of unit normals (c, dim),
    shape (c, dim, dim).

    In 3D, t1 = n x e / |n x e| with e the axis along n's smallest component (the first on a
    tie), t2 = n x t1.
    """
    c, dim = normal.shape
    frames = np.empty((c, dim, dim))
    frames[:, 0] = normal
    if dim == 2:
        frames[:, 1, 0], frames[:, 1, 1] = -normal[:, 1], normal[:, 0]
        return frames
    # n x e_a has components (n_{a+2}, -n_{a+1}) at a+1, a+2 (cyclic) and 0 at a
    axis = np.argmin(np.abs(normal), axis=1)
    rows = np.arange(c)
    after, second = (axis + 1) % 3, (axis + 2) % 3
    t1 = np.zeros((c, 3))
    t1[rows, after] = normal[rows, second]
    t1[rows, second] = -normal[rows, after]
    t1 /= np.sqrt(t1[:, 0] ** 2 + t1[:, 1] ** 2 + t1[:, 2] ** 2)[:, None]
    frames[:, 1] = t1
    # t2 = n x t1
    x, y, z = normal.T
    frames[:, 2, 0] = y * t1[:, 2] - z * t1[:, 1]
    frames[:, 2, 1] = z * t1[:, 0] - x * t1[:, 2]
    frames[:, 2, 2] = x * t1[:, 1] - y * t1[:, 0]
    return frames


def local_delassus(W: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """W (k, k) in contact frames (c, d, d):
    Wl[i a, j b] = frames[i, a] . W[i, j] . frames[j, b].

    As T W T^T = (T (T W)^T)^T with T block-diagonal (block i = frames[i]): twice each row
    block of a C-order matrix turned by its frame, a stack of small contiguous products.
    """
    c, d = frames.shape[:2]
    k = c * d

    def turned(X: np.ndarray) -> np.ndarray:  # T X
        return np.matmul(frames, X.reshape(c, d, k)).reshape(k, k)

    return np.ascontiguousarray(turned(np.ascontiguousarray(turned(W).T)).T)


def velocity(Wl: np.ndarray, y0: np.ndarray, p: np.ndarray) -> np.ndarray:
    """y0 + Wl p, shape (c, d)."""
    return y0 + (Wl @ p.ravel()).reshape(y0.shape)


def residual(
    p: np.ndarray,
    y: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
) -> np.ndarray:
    """Natural-map residual of each contact [m/s], shape (c,).

    min(wnn p_n, y_n + rate) and alpha |p_t - proj(z)| with z = p_t - y_t/alpha projected on
    the disk of radius mu p_n (on the far side when p_n < 0).
    """
    normal = np.minimum(wnn * p[:, 0], y[:, 0] + rate)
    z = p[:, 1:] - y[:, 1:] / alpha[:, None]
    norm = np.sqrt(np.einsum("ij,ij->i", z, z))
    shrink = np.minimum(mu * p[:, 0] / np.where(norm > 0.0, norm, 1.0), 1.0)
    error = p[:, 1:] - z * shrink[:, None]
    return np.hypot(normal, alpha * np.sqrt(np.einsum("ij,ij->i", error, error)))


def project(p: np.ndarray, mu: np.ndarray) -> bool:
    """Put forces p (c, d) into their friction cones, in place; False if already inside."""
    radius = mu * p[:, 0]
    norm = np.sqrt(np.einsum("ij,ij->i", p[:, 1:], p[:, 1:]))
    outside = (radius < 0.0) | (norm > radius)
    if not outside.any():
        return False
    radius = np.maximum(radius, 0.0)
    np.maximum(p[:, 0], 0.0, out=p[:, 0])
    shrink = norm > radius
    p[shrink, 1:] *= (radius[shrink] / norm[shrink])[:, None]
    return True


def statuses(
    p: np.ndarray,
    y: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
) -> np.ndarray:
    """Each contact's status (c,) at forces p and velocities y, by the augmented forces
    zn = p_n - (y_n + rate)/wnn and zt = p_t - y_t/alpha: SEPARATED if zn <= 0, else
    STICKING if |zt| <= mu zn, SLIDING otherwise (along zt/|zt|)."""
    zn = p[:, 0] - (y[:, 0] + rate) / wnn
    zt = p[:, 1:] - y[:, 1:] / alpha[:, None]
    radius = mu * zn
    sliding = (radius <= 0.0) | (np.sqrt(np.einsum("ij,ij->i", zt, zt)) > radius)
    out = np.where(sliding, SLIDING, STICKING)
    out[~(zn > 0.0)] = SEPARATED
    return out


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
    """The semismooth Newton system A x = rhs at p of the contacts not separated by `status`
    (c,), x the step (new forces p - x on the unknowns `columns`, rows of p.ravel()); `key`,
    the unknowns' contacts and statuses (a factor of A serves the same key); the slopes (see
    below) and whether A is symmetric (no contact slides: A is then a principal block of Wl).

    Separated contacts drop out (p = 0); sticking ones keep y_n + rate = 0 and y_t = 0,
    sliding ones y_n + rate = 0 and p_t = radius zt/|zt| with radius = mu zn, zn = p_n -
    (y_n + rate)/wnn and zt = p_t - y_t/alpha, linearized (in 3D with the bending term of
    the direction). In 2D unless `redundant` (several contacts on a node: the system may be
    singular), each sliding contact's tangential unknown is eliminated, one unknown fewer
    each: its row reads dt = mu s dn + (p_t - mu s p_n) (s = sign zt) once its normal row
    holds, so its column folds into its normal one (Wl[:, n] + mu s Wl[:, t]), the rest goes
    to the right-hand side, and its new tangential force is slope p_n with the returned
    slope (c,) (mu s; zero for every other contact). Keys: 2 i + (sliding) per unknown of
    contact i; eliminated systems' are negative (4 i + 1, 2 for a sticking contact's
    unknowns, 4 i + 3 for a sliding one's).
    """
    c, d = p.shape
    k = c * d
    on = np.flatnonzero(status != SEPARATED)
    off = np.flatnonzero(status == SEPARATED)
    slide = status == SLIDING
    flat_p = p.ravel()
    loaded = p[off].any()  # separated contacts with a force: moved to p = 0 exactly
    dropped = (off[:, None] * d + np.arange(d)).ravel()
    all_columns = (on[:, None] * d + np.arange(d)).ravel()
    zt = p[:, 1:] - y[:, 1:] / alpha[:, None]
    slope = np.zeros(c)
    symmetric = not slide.any()
    if d == 2 and not symmetric and not redundant:
        sign = np.sign(zt[:, 0])
        slope[slide] = mu[slide] * sign[slide]
        moving = np.flatnonzero(slide)
        shift = p[moving, 1] - slope[moving] * p[moving, 0]
        sliding_on = slide[on]
        kept = np.ones(2 * on.size, bool)
        kept[1::2] = ~sliding_on  # a sliding contact keeps its normal unknown only
        columns = all_columns[kept]
        codes = np.empty(2 * on.size, np.int64)
        codes[0::2] = np.where(sliding_on, -(4 * on + 3), -(4 * on + 1))
        codes[1::2] = -(4 * on + 2)
        fold = np.zeros(2 * on.size)
        fold[0::2] = slope[on]
        fold = fold[kept]
        source = Wl[columns]
        rhs = y.ravel()[columns]
        normal = columns % 2 == 0
        rhs[normal] += rate[columns[normal] // 2]
        if loaded:
            rhs -= source[:, dropped] @ flat_p[dropped]
        rhs -= source[:, 2 * moving + 1] @ shift
        A = source[:, columns]
        folded = np.flatnonzero(fold)
        A[:, folded] += fold[folded] * source[:, columns[folded] + 1]
        return A, rhs, columns, codes[kept], slope, symmetric
    columns = all_columns
    source = Wl[columns]
    rhs = y.ravel()[columns]
    rhs[::d] += rate[on]
    moving = np.flatnonzero(slide)
    if moving.size:  # the sliding contacts' tangential rows
        base = moving * d
        radius = mu[moving] * (p[moving, 0] - (y[moving, 0] + rate[moving]) / wnn[moving])
        norm = np.sqrt(np.einsum("ij,ij->i", zt[moving], zt[moving]))
        safe = np.where(norm > 0.0, norm, 1.0)
        direction = np.where((norm > 0.0)[:, None], zt[moving] / safe[:, None], 0.0)
        bent = np.where(norm > 0.0, radius / safe, 0.0)
        if d == 2:  # direction = +-1: no bending term
            bend = np.zeros((moving.size, 1, 1))
        else:  # bend = bent (I - direction direction^T)
            outer = direction[:, :, None] * direction[:, None, :]
            bend = bent[:, None, None] * (np.eye(2) - outer)
        normal_rows = Wl[base]  # (s, k)
        tangential_rows = Wl[base[:, None] + np.arange(1, d)]  # (s, d - 1, k)
        rows = (direction * (mu[moving] / wnn[moving])[:, None])[:, :, None] * normal_rows[:, None]
        rows += np.einsum("stu,suk->stk", bend / alpha[moving, None, None], tangential_rows)
        s = np.arange(moving.size)
        rows[s, :, base] -= mu[moving, None] * direction
        rows[s[:, None], np.arange(d - 1), base[:, None] + np.arange(1, d)] += 1.0
        tangential = base[:, None, None] + np.arange(1, d)
        rows[s[:, None, None], np.arange(d - 1)[:, None], tangential] -= bend
        replaced = (np.searchsorted(on, moving)[:, None] * d + np.arange(1, d)).ravel()
        source[replaced] = rows.reshape(-1, k)
        rhs[replaced] = (p[moving, 1:] - radius[:, None] * direction).ravel()
    if loaded:
        rhs -= source[:, dropped] @ flat_p[dropped]
    key = np.repeat(2 * on + slide[on], d)
    return source[:, columns], rhs, columns, key, slope, symmetric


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
    """The new forces of a Newton step (p - step on `columns`, zero elsewhere; an eliminated
    tangential force slope p_n, `newton_system`), their velocities, the forces put in their
    friction cones (`project`), the velocities of those and their largest residual (NaN if
    any is)."""
    new = np.zeros(p.shape)
    new.ravel()[columns] = p.ravel()[columns] - step
    if p.shape[1] == 2:
        new[:, 1] += slope * new[:, 0]
    y = velocity(Wl, y0, new)
    projected = new.copy()
    projected_y = velocity(Wl, y0, projected) if project(projected, mu) else y
    largest = residual(projected, projected_y, rate, mu, wnn, alpha).max(initial=0.0)
    return new, y, projected, projected_y, float(largest)
