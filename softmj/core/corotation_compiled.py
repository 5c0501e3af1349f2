"""The per-element pass of a corotational step compiled (numba): rotations, forces, and
the turned element matrices applied without being made.

`inverted_count` counts the elements whose deformation gradient has det F <= 0 (inverted or
flat; `softmj.core.outputs.inverted_elements` is its numpy twin), cheap enough to check after
every step. `turned_system` does in one loop over the elements what softmj.core.corotation and
softmj.core.integrators.corotational (`element_pass_numpy`) do in numpy for one sweep of a
step: each element's rotation R (the polar factor of F at the theta point's positions), its
stress there (springs on the co-rotated strain R^T F - I; dashpots and the modes' new memory
on that strain's mean rate over the step, the strain at the end less that at the start, each
in its own rotation; plus the modes' given stress) and the element forces V R sigma grad N_a.
It exists because the numpy version costs dozens of batched calls per sweep (an SVD of every
element, einsums over 12 x 12 element matrices) where this is one pass of a few hundred flops
per element: tests/test_corotation_kernels.py compares the two on random and inverted meshes.

`turned_product` applies the step's turned element matrices V (lam h_a h_b^T + mu ((g_a .
g_b) I + h_b h_a^T)), h = R g, to a vector element by element, and `corotated_rates` gives
the co-rotated strain rates B R^T x_e: the conjugate gradients' products and the step's
strains after its solve, with no matrix made (summing 12 x 12 element matrices into CSR data
every step cost as much as the rest of the pass; their numpy twins are
`softmj.core.integrators.corotational.element_operator` and `corotated_rate`).

These three kernels and `turned_system` are made per dimension (`_turned_system_kernel`
etc.), d fixed at compile time so that numba unrolls their 3 x 3 and 4 x 3 loops: the element
pass then costs about 0.6x what it did with d read from the arrays' shapes, the product about
0.3x (10^3 nodes, same process).

The rotation is the polar factor by Newton's iteration X <- (X + X^-T) / 2 (scaled by
|det X|^(-1/d) while far from orthogonal), which converges for det F > 0 to the same factor as
the SVD; a flat or inverted element (det F <= NEWTON_DET_FLOOR) takes the SVD with its
reflection moved into the smallest singular value, as softmj.core.corotation does.

A step's rotations are close to known ones (the last step's, the step start's), so
`rotation_near` finds a 3D rotation by Newton's method on the rotation itself from such a
guess: it maximizes tr(R^T F) over proper rotations, whose maximum is the polar factor above
(with the reflection in the smallest singular value, the orthogonal Procrustes problem).
With M = R^T F, g = axial(M - M^T) and H = tr(M) I - sym(M) it steps R <- R cay(H^-1 g)
(the Cayley rotation, exp to second order), about 2-3 cheap steps instead of the 4-5 of the
polar Newton iteration from F. It falls back to `polar_rotation` when det F <= NEWTON_DET_FLOOR,
when H is not positive definite (the guess is not near the maximum: a saddle 180 degrees off
has g = 0 too), when a step is longer than WARM_REACH or after WARM_STEPS.
"""

from __future__ import annotations

import numba
import numpy as np

#: Below this det F an element's rotation comes from the SVD (Newton needs det F > 0).
NEWTON_DET_FLOOR = 1e-2
#: Newton stops when no entry changes by more than this.
NEWTON_TOL = 1e-14
NEWTON_STEPS = 30
#: `rotation_near` stops after a step no longer than this [rad]: Newton's next would be
#: about its square, below round-off.
WARM_TOL = 1e-8
#: `rotation_near` takes the cold path after a step longer than this [rad] or WARM_STEPS.
WARM_REACH = 0.5
WARM_STEPS = 8


@numba.njit(cache=True, inline="always")
def _det(X: np.ndarray) -> float:
    if X.shape[0] == 2:
        return X[0, 0] * X[1, 1] - X[0, 1] * X[1, 0]
    return (
        X[0, 0] * (X[1, 1] * X[2, 2] - X[1, 2] * X[2, 1])
        - X[0, 1] * (X[1, 0] * X[2, 2] - X[1, 2] * X[2, 0])
        + X[0, 2] * (X[1, 0] * X[2, 1] - X[1, 1] * X[2, 0])
    )


@numba.njit(cache=True, inline="always")
def _inverse_transpose(X: np.ndarray, det: float, out: np.ndarray) -> None:
    """X^-T (the cofactor matrix over det) into out."""
    if X.shape[0] == 2:
        out[0, 0], out[0, 1] = X[1, 1] / det, -X[1, 0] / det
        out[1, 0], out[1, 1] = -X[0, 1] / det, X[0, 0] / det
        return
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            out[i, j] = (X[i1, j1] * X[i2, j2] - X[i1, j2] * X[i2, j1]) / det


@numba.njit(cache=True)
def polar_rotation(F: np.ndarray, R: np.ndarray) -> None:
    """The inversion-safe polar rotation of F (d, d) into R (module docstring)."""
    d = F.shape[0]
    det = _det(F)
    if det > NEWTON_DET_FLOOR:
        X = F.copy()
        inverse_t = np.empty_like(F)
        for _ in range(NEWTON_STEPS):
            det = _det(X)
            scale = abs(det) ** (-1.0 / d)
            scaled = scale if abs(scale - 1.0) > 1e-3 else 1.0
            _inverse_transpose(X, det, inverse_t)
            change = 0.0
            for i in range(d):
                for j in range(d):
                    new = 0.5 * (scaled * X[i, j] + inverse_t[i, j] / scaled)
                    change = max(change, abs(new - X[i, j]))
                    X[i, j] = new
            if change <= NEWTON_TOL:
                R[:, :] = X
                return
    U, _, Vt = np.linalg.svd(F)
    if _det(U) * _det(Vt) < 0.0:
        for i in range(d):
            U[i, d - 1] = -U[i, d - 1]
    R[:, :] = U @ Vt


@numba.njit(cache=True)
def rotation_near(F: np.ndarray, guess: np.ndarray, R: np.ndarray) -> None:
    """The polar rotation of F (3, 3) into R by Newton's method from a nearby rotation guess
    (module docstring); 2D F and the cases it does not take go to `polar_rotation`."""
    if F.shape[0] != 3 or _det(F) <= NEWTON_DET_FLOOR:
        polar_rotation(F, R)
        return
    r00, r01, r02 = guess[0, 0], guess[0, 1], guess[0, 2]
    r10, r11, r12 = guess[1, 0], guess[1, 1], guess[1, 2]
    r20, r21, r22 = guess[2, 0], guess[2, 1], guess[2, 2]
    f00, f01, f02 = F[0, 0], F[0, 1], F[0, 2]
    f10, f11, f12 = F[1, 0], F[1, 1], F[1, 2]
    f20, f21, f22 = F[2, 0], F[2, 1], F[2, 2]
    for _ in range(WARM_STEPS):
        # M = R^T F
        m00 = r00 * f00 + r10 * f10 + r20 * f20
        m01 = r00 * f01 + r10 * f11 + r20 * f21
        m02 = r00 * f02 + r10 * f12 + r20 * f22
        m10 = r01 * f00 + r11 * f10 + r21 * f20
        m11 = r01 * f01 + r11 * f11 + r21 * f21
        m12 = r01 * f02 + r11 * f12 + r21 * f22
        m20 = r02 * f00 + r12 * f10 + r22 * f20
        m21 = r02 * f01 + r12 * f11 + r22 * f21
        m22 = r02 * f02 + r12 * f12 + r22 * f22
        g0, g1, g2 = m21 - m12, m02 - m20, m10 - m01
        trace = m00 + m11 + m22
        a, b, c = trace - m00, trace - m11, trace - m22
        p, q, r = -0.5 * (m12 + m21), -0.5 * (m02 + m20), -0.5 * (m01 + m10)
        # H = [[a, r, q], [r, b, p], [q, p, c]]: positive definite by its leading minors
        minor = a * b - r * r
        k00, k01, k02 = b * c - p * p, q * p - r * c, r * p - q * b  # adjugate of H
        k11, k12 = a * c - q * q, q * r - a * p
        det = a * k00 + r * k01 + q * k02
        if a <= 0.0 or minor <= 0.0 or det <= 0.0:
            break
        w0 = (k00 * g0 + k01 * g1 + k02 * g2) / det
        w1 = (k01 * g0 + k11 * g1 + k12 * g2) / det
        w2 = (k02 * g0 + k12 * g1 + minor * g2) / det
        size = max(abs(w0), abs(w1), abs(w2))
        if size > WARM_REACH:
            break
        x, y, z = 0.5 * w0, 0.5 * w1, 0.5 * w2  # the quaternion (1, w / 2): C = cay([w]x)
        n = 1.0 / (1.0 + x * x + y * y + z * z)
        c00, c01, c02 = n * (1 + x * x - y * y - z * z), 2 * n * (x * y - z), 2 * n * (x * z + y)
        c10, c11, c12 = 2 * n * (x * y + z), n * (1 - x * x + y * y - z * z), 2 * n * (y * z - x)
        c20, c21, c22 = 2 * n * (x * z - y), 2 * n * (y * z + x), n * (1 - x * x - y * y + z * z)
        r00, r01, r02 = (
            r00 * c00 + r01 * c10 + r02 * c20,
            r00 * c01 + r01 * c11 + r02 * c21,
            r00 * c02 + r01 * c12 + r02 * c22,
        )
        r10, r11, r12 = (
            r10 * c00 + r11 * c10 + r12 * c20,
            r10 * c01 + r11 * c11 + r12 * c21,
            r10 * c02 + r11 * c12 + r12 * c22,
        )
        r20, r21, r22 = (
            r20 * c00 + r21 * c10 + r22 * c20,
            r20 * c01 + r21 * c11 + r22 * c21,
            r20 * c02 + r21 * c12 + r22 * c22,
        )
        if size <= WARM_TOL:
            R[0, 0], R[0, 1], R[0, 2] = r00, r01, r02
            R[1, 0], R[1, 1], R[1, 2] = r10, r11, r12
            R[2, 0], R[2, 1], R[2, 2] = r20, r21, r22
            _orthogonalize(R)
            return
    polar_rotation(F, R)


@numba.njit(cache=True, inline="always")
def _orthogonalize(R: np.ndarray) -> None:
    """One Newton-Schulz step R <- R (3 I - R^T R) / 2 in place: R is carried from step to
    step, and this keeps its rounding from adding up. (N = (3 I - R^T R) / 2 in scalars: an
    array for it, allocated per element, cost as much as the rest of `rotation_near`.)"""
    c0, c1, c2 = R[:, 0], R[:, 1], R[:, 2]
    n00 = 1.5 - 0.5 * (c0[0] * c0[0] + c0[1] * c0[1] + c0[2] * c0[2])
    n11 = 1.5 - 0.5 * (c1[0] * c1[0] + c1[1] * c1[1] + c1[2] * c1[2])
    n22 = 1.5 - 0.5 * (c2[0] * c2[0] + c2[1] * c2[1] + c2[2] * c2[2])
    n01 = -0.5 * (c0[0] * c1[0] + c0[1] * c1[1] + c0[2] * c1[2])
    n02 = -0.5 * (c0[0] * c2[0] + c0[1] * c2[1] + c0[2] * c2[2])
    n12 = -0.5 * (c1[0] * c2[0] + c1[1] * c2[1] + c1[2] * c2[2])
    for i in range(3):
        r0, r1, r2 = R[i, 0], R[i, 1], R[i, 2]
        R[i, 0] = r0 * n00 + r1 * n01 + r2 * n02
        R[i, 1] = r0 * n01 + r1 * n11 + r2 * n12
        R[i, 2] = r0 * n02 + r1 * n12 + r2 * n22


@numba.njit(cache=True, inline="always")
def sym_voigt(M: np.ndarray, shift: float, out: np.ndarray) -> None:
    """The Voigt strain (engineering shear) of sym(M) - shift I into out."""
    d = M.shape[0]
    for i in range(d):
        out[i] = M[i, i] - shift
    if d == 2:
        out[2] = M[0, 1] + M[1, 0]
    else:
        out[3] = M[1, 2] + M[2, 1]
        out[4] = M[2, 0] + M[0, 2]
        out[5] = M[0, 1] + M[1, 0]


@numba.njit(cache=True, inline="always")
def _tensor(voigt: np.ndarray, d: int, out: np.ndarray) -> None:
    """The symmetric stress tensor of a Voigt stress."""
    for i in range(d):
        out[i, i] = voigt[i]
    if d == 2:
        out[0, 1] = out[1, 0] = voigt[2]
    else:
        out[1, 2] = out[2, 1] = voigt[3]
        out[2, 0] = out[0, 2] = voigt[4]
        out[0, 1] = out[1, 0] = voigt[5]


@numba.njit(cache=True, inline="always")
def _gradient(
    rest: np.ndarray, field: np.ndarray, dofs: np.ndarray, g: np.ndarray, e: int, out: np.ndarray
) -> None:
    """sum_a (rest_a + field_a) g_a^T of element e into out: its deformation gradient (the
    sizes from out's shape, fixed when out is a kernel's own (d, d) scratch)."""
    d = out.shape[0]
    n_corners = d + 1
    for i in range(d):
        for j in range(d):
            total = 0.0
            for a in range(n_corners):
                k = a * d + i
                total += (rest[e, k] + field[dofs[e, k]]) * g[a, j]
            out[i, j] = total


@numba.njit(cache=True, inline="always")
def product(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """A B into out, all (d, d) (the size from out's shape)."""
    d = out.shape[0]
    for i in range(d):
        for j in range(d):
            total = 0.0
            for k in range(d):
                total += A[i, k] * B[k, j]
            out[i, j] = total


@numba.njit(cache=True, inline="always")
def _corotated(R: np.ndarray, F: np.ndarray, M: np.ndarray, out: np.ndarray) -> None:
    """The Voigt strain of R^T F - I into out (M: scratch)."""
    d = F.shape[0]
    for i in range(d):
        for j in range(d):
            total = 0.0
            for k in range(d):
                total += R[k, i] * F[k, j]
            M[i, j] = total
    sym_voigt(M, 1.0, out)


def _turned_system_kernel(d: int):
    """`turned_system`'s kernel for dimension d (fixed at compile time, as `turned_product`'s)."""
    n_corners = d + 1
    n_strain = 3 if d == 2 else 6

    @numba.njit(cache=True)
    def kernel(
        rest: np.ndarray,
        dofs: np.ndarray,
        gradients: np.ndarray,
        volumes: np.ndarray,
        u_start: np.ndarray,
        u_theta: np.ndarray,
        u_end: np.ndarray,
        end_is_theta: bool,
        dt: float,
        spring: np.ndarray,
        rate_pairs: np.ndarray,
        mode_stress: np.ndarray,
        guess: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n_cells = gradients.shape[0]
        rotations = np.empty((n_cells, d, d))
        force = np.zeros(u_theta.size)
        strains = np.empty((n_cells, n_strain))
        ends = strains if end_is_theta else np.empty((n_cells, n_strain))
        end_rotations = rotations if end_is_theta else np.empty((n_cells, d, d))
        starts = np.empty((n_cells, n_strain))
        F = np.empty((d, d))
        M = np.empty((d, d))
        R0 = np.empty((d, d))
        rate = np.empty(n_strain)
        voigt = np.empty(n_strain)
        sigma = np.empty((d, d))
        local = np.empty(d)
        for e in range(n_cells):
            g = gradients[e]
            _gradient(rest, u_start, dofs, g, e, F)
            if guess.shape[0]:
                rotation_near(F, guess[e], R0)
            else:
                polar_rotation(F, R0)
            _corotated(R0, F, M, starts[e])
            _gradient(rest, u_theta, dofs, g, e, F)
            R = rotations[e]
            rotation_near(F, R0, R)
            strain = strains[e]
            _corotated(R, F, M, strain)
            if not end_is_theta:
                _gradient(rest, u_end, dofs, g, e, F)
                rotation_near(F, R, end_rotations[e])
                _corotated(end_rotations[e], F, M, ends[e])
            for k in range(n_strain):
                rate[k] = (ends[e, k] - starts[e, k]) / dt
            strain_trace = rate_trace = 0.0
            for i in range(d):
                strain_trace += strain[i]
                rate_trace += rate[i]
            lam, mu = spring[e, 0], spring[e, 1]
            lam_rate, mu_rate = rate_pairs[e, 0], rate_pairs[e, 1]
            for k in range(n_strain):
                weight = 2.0 if k < d else 1.0  # I_mu
                voigt[k] = mode_stress[e, k] + weight * (mu * strain[k] + mu_rate * rate[k])
                if k < d:
                    voigt[k] += lam * strain_trace + lam_rate * rate_trace
            _tensor(voigt, d, sigma)
            V = volumes[e]
            for a in range(n_corners):  # forces V R (sigma g_a)
                for i in range(d):
                    total = 0.0
                    for j in range(d):
                        total += sigma[i, j] * g[a, j]
                    local[i] = total
                for i in range(d):
                    total = 0.0
                    for k in range(d):
                        total += R[i, k] * local[k]
                    force[dofs[e, a * d + i]] += V * total
        return rotations, end_rotations, force, strains, ends, starts

    return kernel


_TURNED_SYSTEM = {d: _turned_system_kernel(d) for d in (2, 3)}


def turned_system(
    rest: np.ndarray,
    dofs: np.ndarray,
    gradients: np.ndarray,
    volumes: np.ndarray,
    u_start: np.ndarray,
    u_theta: np.ndarray,
    u_end: np.ndarray,
    end_is_theta: bool,
    dt: float,
    spring: np.ndarray,
    rate_pairs: np.ndarray,
    mode_stress: np.ndarray,
    guess: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One sweep's element pass (module docstring).

    Args:
        rest: (c, nd) rest corner coordinates; dofs: (c, nd) their DOFs; gradients:
            (c, d + 1, d) rest shape-function gradients; volumes: (c,).
        u_start, u_theta, u_end: (n,) the displacements at the step's start, theta point and
            end (end_is_theta for theta = 1: the end not taken twice); each element's co-rotated
            strain there (each in its own rotation) gives the springs' strain (at the theta
            point) and the mean strain rate over the step (end less start, over dt) that
            the dashpots and the modes feel: rigid spin of a strained element is none.
        dt: the step [s].
        spring, rate_pairs: (c, 2) the [lam, mu] of the springs and of the strain rate;
        mode_stress: (c, n_strain) the modes' stress from their memory at the step start.
        guess: (c, d, d) rotations near those at u_start (the last pass's), or (0, d, d):
            none. The start's rotations are found from it, the theta point's from the
            start's and the end's from the theta point's (`rotation_near`).

    Returns:
        R (c, d, d) at the theta point and at the end; the element forces sum_e V B'^T sigma
        (n,); the co-rotated strains at the theta point, the end and the start (c, n_strain)
        each.
    """
    return _TURNED_SYSTEM[gradients.shape[2]](
        rest,
        dofs,
        gradients,
        volumes,
        u_start,
        u_theta,
        u_end,
        end_is_theta,
        dt,
        spring,
        rate_pairs,
        mode_stress,
        guess,
    )


def _turned_product_kernel(d: int):
    """`turned_product`'s kernel for dimension d: d fixed at compile time lets the small loops
    be unrolled (4x faster than d from the arrays' shape, measured at 10^3 nodes)."""
    n_corners = d + 1

    @numba.njit(cache=True)
    def kernel(
        turned_gradients: np.ndarray, dofs: np.ndarray, lam_mu: np.ndarray, x: np.ndarray
    ) -> np.ndarray:
        out = np.zeros(x.size)
        G = np.empty((d, d))
        for e in range(turned_gradients.shape[0]):
            h = turned_gradients[e]
            for i in range(d):
                for j in range(d):
                    total = 0.0
                    for b in range(n_corners):
                        total += x[dofs[e, b * d + i]] * h[b, j]
                    G[i, j] = total
            trace = 0.0
            for i in range(d):
                trace += G[i, i]
            lam, mu = lam_mu[e, 0], lam_mu[e, 1]
            for a in range(n_corners):
                for i in range(d):
                    total = lam * trace * h[a, i]
                    for j in range(d):
                        total += mu * (G[i, j] + G[j, i]) * h[a, j]
                    out[dofs[e, a * d + i]] += total
        return out

    return kernel


def _corotated_rates_kernel(d: int):
    """`corotated_rates`' kernel for dimension d (fixed at compile time, as above)."""
    n_corners = d + 1
    n_strain = 3 if d == 2 else 6

    @numba.njit(cache=True)
    def kernel(
        rotations: np.ndarray, gradients: np.ndarray, dofs: np.ndarray, x: np.ndarray
    ) -> np.ndarray:
        out = np.empty((gradients.shape[0], n_strain))
        G = np.empty((d, d))
        M = np.empty((d, d))
        for e in range(gradients.shape[0]):
            g = gradients[e]
            for i in range(d):
                for j in range(d):
                    total = 0.0
                    for b in range(n_corners):
                        total += x[dofs[e, b * d + i]] * g[b, j]
                    G[i, j] = total
            R = rotations[e]
            for i in range(d):
                for j in range(d):
                    total = 0.0
                    for k in range(d):
                        total += R[k, i] * G[k, j]
                    M[i, j] = total
            sym_voigt(M, 0.0, out[e])
        return out

    return kernel


def _turned_gradients_kernel(d: int):
    """`turned_gradients`' kernel for dimension d (fixed at compile time, as above)."""
    n_corners = d + 1

    @numba.njit(cache=True)
    def kernel(rotations: np.ndarray, gradients: np.ndarray) -> np.ndarray:
        out = np.empty(gradients.shape)
        for e in range(gradients.shape[0]):
            for a in range(n_corners):
                for i in range(d):
                    total = 0.0
                    for k in range(d):
                        total += rotations[e, i, k] * gradients[e, a, k]
                    out[e, a, i] = total
        return out

    return kernel


_TURNED_PRODUCT = {d: _turned_product_kernel(d) for d in (2, 3)}
_TURNED_GRADIENTS = {d: _turned_gradients_kernel(d) for d in (2, 3)}
_COROTATED_RATES = {d: _corotated_rates_kernel(d) for d in (2, 3)}


def turned_product(
    turned_gradients: np.ndarray, dofs: np.ndarray, lam_mu: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """sum_e K_e x_e (n,) of the turned element matrices K_e = V (lam h_a h_b^T + mu ((g_a .
    g_b) I + h_b h_a^T)) without making them: with G = sum_b x_b h_b^T (the gradient of x seen
    through the rotated gradients h = R g), corner a gets (lam tr G I + mu (G + G^T)) h_a.
    turned_gradients (c, d + 1, d) the h of each element, dofs (c, nd), lam_mu (c, 2) the
    [lam, mu] of each element times its volume, x (n,)."""
    return _TURNED_PRODUCT[turned_gradients.shape[2]](turned_gradients, dofs, lam_mu, x)


def turned_gradients(rotations: np.ndarray, gradients: np.ndarray) -> np.ndarray:
    """h_a = R g_a of each element (c, d + 1, d): its shape-function gradients turned by its
    rotation (c, d, d), what `turned_product` takes."""
    return _TURNED_GRADIENTS[gradients.shape[2]](rotations, gradients)


def corotated_rates(
    rotations: np.ndarray, gradients: np.ndarray, dofs: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """B R^T x_e of each element (c, n_strain): the Voigt strain of R^T sum_b x_b g_b^T, the
    strain rate of corner velocities x (n,) in frames turned by R (c, d, d), held fixed."""
    return _COROTATED_RATES[gradients.shape[2]](rotations, gradients, dofs, x)


@numba.njit(cache=True)
def inverted_count(rest: np.ndarray, dofs: np.ndarray, gradients: np.ndarray, u: np.ndarray) -> int:
    """How many elements have det F <= 0 at displacement u (n,): rest (c, nd) corner
    coordinates, dofs (c, nd), gradients (c, d + 1, d)."""
    n_cells, _, d = gradients.shape
    F = np.empty((d, d))
    count = 0
    for e in range(n_cells):
        _gradient(rest, u, dofs, gradients[e], e, F)
        if _det(F) <= 0.0:
            count += 1
    return count
