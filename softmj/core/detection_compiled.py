"""The contact search of softmj.core.detection compiled (numba), for shapes without hulls.

`search_pairs` computes what softmj.core.detection.search_pairs computes in numpy, in one loop
over the (shape, node) pairs: the reach, the frame change, the pre-filter, the signed distance
and outward normal of the primitive (softmj.core.shapes' formulas and tie rules, one point at a
time), the hit test and, per hit, the normal and surface velocity in the body frame (2D:
projected, renormalized, dropped when mostly out of the plane), and each shape's clearance.
`clear_since` is softmj.core.detection.clear_since, the check that lets a body found clear
skip its searches. Both exist because numpy's per-call overhead dominates them at the sizes
of a coupling step (a few shapes, a few hundred nodes: dozens of numpy calls of a few
microseconds each against one compiled call); tests/test_detect_kernels.py compares each with
its numpy twin on random inputs.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# The kind codes of softmj.core.shapes.KIND_CODES (numba reads them as constants).
from softmj.core.shapes import BOX, CAPSULE, CYLINDER, ELLIPSOID, PLANE, SPHERE


@numba.njit(cache=True, inline="always")
def _sign(x: float) -> float:
    return 1.0 if x >= 0.0 else -1.0


@numba.njit(cache=True, inline="always")
def _positive(x: float) -> float:
    """max(x, 0), NaN kept (as np.maximum)."""
    return 0.0 if x <= 0.0 else x


@numba.njit(cache=True)
def _primitive(
    kind: int, s0: float, s1: float, s2: float, x: float, y: float, z: float
) -> tuple[float, float, float, float]:
    """Signed distance and outward normal (distance, nx, ny, nz) of the local point (x, y, z)
    to the primitive `kind` of size (s0, s1, s2): softmj.core.shapes' formulas and tie rules."""
    if kind == PLANE:
        return z, 0.0, 0.0, 1.0
    if kind == SPHERE or kind == CAPSULE:
        w = z if kind == SPHERE else z - min(max(z, -s1), s1)
        norm = math.sqrt(x * x + y * y + w * w)
        if norm != 0.0:
            return norm - s0, x / norm, y / norm, w / norm
        if kind == SPHERE:
            return -s0, 0.0, 0.0, 1.0
        return -s0, 1.0, 0.0, 0.0
    if kind == BOX:
        qx, qy, qz = abs(x) - s0, abs(y) - s1, abs(z) - s2
        ox, oy, oz = _positive(qx), _positive(qy), _positive(qz)
        norm = math.sqrt(ox * ox + oy * oy + oz * oz)
        if norm != 0.0:
            return norm, _sign(x) * ox / norm, _sign(y) * oy / norm, _sign(z) * oz / norm
        if qx >= qy and qx >= qz:
            return qx, _sign(x), 0.0, 0.0
        if qy >= qz:
            return qy, 0.0, _sign(y), 0.0
        return qz, 0.0, 0.0, _sign(z)
    if kind == CYLINDER:
        rho = math.sqrt(x * x + y * y)
        rx, ry = (x / rho, y / rho) if rho > 0.0 else (1.0, 0.0)
        q0, q1 = rho - s0, abs(z) - s1
        o0, o1 = _positive(q0), _positive(q1)
        norm = math.sqrt(o0 * o0 + o1 * o1)
        if norm != 0.0:
            return norm, o0 * rx / norm, o0 * ry / norm, o1 * _sign(z) / norm
        if q0 >= q1:
            return q0, rx, ry, 0.0
        return q1, 0.0, 0.0, _sign(z)
    if kind == ELLIPSOID:
        sx, sy, sz = x / s0, y / s1, z / s2
        gx, gy, gz = x / (s0 * s0), y / (s1 * s1), z / (s2 * s2)
        k0 = math.sqrt(sx * sx + sy * sy + sz * sz)
        k1 = math.sqrt(gx * gx + gy * gy + gz * gz)
        if k1 != 0.0:
            return k0 * (k0 - 1.0) / k1, gx / k1, gy / k1, gz / k1
        if s0 <= s1 and s0 <= s2:
            return -s0, 1.0, 0.0, 0.0
        if s1 <= s2:
            return -s1, 0.0, 1.0, 0.0
        return -s2, 0.0, 0.0, 1.0
    return np.nan, np.nan, np.nan, np.nan


@numba.njit(cache=True)
def _reaches(
    moving: np.ndarray,
    linear: np.ndarray,
    angular: np.ndarray,
    rbound: np.ndarray,
    margin: float,
    dt: float,
) -> np.ndarray:
    """softmj.core.detection.reaches on the motion's and table's arrays."""
    fastest = 0.0
    for a in range(moving.shape[0]):
        square = 0.0
        for j in range(moving.shape[1]):
            square += moving[a, j] * moving[a, j]
        if square > fastest or square != square:  # a NaN speed stays NaN
            fastest = square
    reach = np.empty(rbound.size)
    for s in range(rbound.size):
        lin = math.sqrt(linear[s, 0] ** 2 + linear[s, 1] ** 2 + linear[s, 2] ** 2)
        ang = math.sqrt(angular[s, 0] ** 2 + angular[s, 1] ** 2 + angular[s, 2] ** 2)
        reach[s] = margin + 2.0 * dt * (lin + ang * rbound[s] + math.sqrt(fastest))
    return reach


@numba.njit(cache=True)
def search_pairs(
    points: np.ndarray,
    moving: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
    linear: np.ndarray,
    angular: np.ndarray,
    kinds: np.ndarray,
    sizes: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    rbound: np.ndarray,
    margin: float,
    dt: float,
    frame: np.ndarray,
    min_in_plane: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """softmj.core.detection.search_pairs on the table's and motion's arrays (no convex
    kinds): (slots, node, gap, normal, velocity) of the hits and the clearance (g,)."""
    g, k, dim = kinds.size, points.shape[0], frame.shape[1]
    reach = _reaches(moving, linear, angular, rbound, margin, dt)
    slots, node = np.empty(g * k, np.int64), np.empty(g * k, np.int64)
    gap, normal, velocity = np.empty(g * k), np.empty((g * k, dim)), np.empty((g * k, dim))
    clearance = np.empty(g)
    m = 0
    for s in range(g):
        kind, r, R = kinds[s], reach[s], rotation[s]
        least = np.inf
        for a in range(k):
            ox = points[a, 0] - position[s, 0]
            oy = points[a, 1] - position[s, 1]
            oz = points[a, 2] - position[s, 2]
            x = ox * R[0, 0] + oy * R[1, 0] + oz * R[2, 0]
            y = ox * R[0, 1] + oy * R[1, 1] + oz * R[2, 1]
            z = ox * R[0, 2] + oy * R[1, 2] + oz * R[2, 2]
            if kind == ELLIPSOID:
                centre = math.sqrt(ox * ox + oy * oy + oz * oz)
                near, apart = centre < rbound[s] + r, centre - rbound[s]
            else:
                bx = max(lower[s, 0] - x, 0.0, x - upper[s, 0])
                by = max(lower[s, 1] - y, 0.0, y - upper[s, 1])
                bz = max(lower[s, 2] - z, 0.0, z - upper[s, 2])
                near = (
                    lower[s, 0] - r <= x <= upper[s, 0] + r
                    and lower[s, 1] - r <= y <= upper[s, 1] + r
                    and lower[s, 2] - r <= z <= upper[s, 2] + r
                )
                apart = math.sqrt(bx * bx + by * by + bz * bz)
            if not near:
                least = min(least, apart) if apart == apart else -np.inf
                continue
            d, nx, ny, nz = _primitive(kind, sizes[s, 0], sizes[s, 1], sizes[s, 2], x, y, z)
            least = min(least, d) if d == d and kind != ELLIPSOID else -np.inf
            if not d < r:
                continue
            wx = R[0, 0] * nx + R[0, 1] * ny + R[0, 2] * nz
            wy = R[1, 0] * nx + R[1, 1] * ny + R[1, 2] * nz
            wz = R[2, 0] * nx + R[2, 1] * ny + R[2, 2] * nz
            vx = linear[s, 0] + (angular[s, 1] * oz - angular[s, 2] * oy)
            vy = linear[s, 1] + (angular[s, 2] * ox - angular[s, 0] * oz)
            vz = linear[s, 2] + (angular[s, 0] * oy - angular[s, 1] * ox)
            for j in range(dim):  # to the body frame: v @ frame
                normal[m, j] = wx * frame[0, j] + wy * frame[1, j] + wz * frame[2, j]
                velocity[m, j] = vx * frame[0, j] + vy * frame[1, j] + vz * frame[2, j]
            if dim == 2:
                length = math.sqrt(normal[m, 0] ** 2 + normal[m, 1] ** 2)
                if not length >= min_in_plane:
                    continue
                normal[m, 0] /= length
                normal[m, 1] /= length
            slots[m], node[m], gap[m] = s, a, d
            m += 1
        clearance[s] = least
    return slots[:m], node[:m], gap[:m], normal[:m], velocity[:m], clearance


@numba.njit(cache=True)
def clear_since(
    clearance: np.ndarray,
    cleared: np.ndarray,
    then_points: np.ndarray,
    then_position: np.ndarray,
    then_rotation: np.ndarray,
    nodes: np.ndarray,
    points: np.ndarray,
    moving: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
    linear: np.ndarray,
    angular: np.ndarray,
    kinds: np.ndarray,
    rbound: np.ndarray,
    margin: float,
    dt: float,
) -> bool:
    """softmj.core.detection.clear_since on the clearance's (clearance, nodes `cleared`,
    points and shape poses then), the motion's and the table's arrays."""
    if nodes.size != cleared.size:
        return False
    moved = 0.0
    for a in range(nodes.size):
        if nodes[a] != cleared[a]:
            return False
        square = 0.0
        for i in range(3):
            square += (points[a, i] - then_points[a, i]) ** 2
        if square > moved or square != square:
            moved = square
    moved = math.sqrt(moved)
    reach = _reaches(moving, linear, angular, rbound, margin, dt)
    for s in range(kinds.size):
        shift = turned = 0.0
        for i in range(3):
            shift += (position[s, i] - then_position[s, i]) ** 2
            for j in range(3):
                turned += (rotation[s, i, j] - then_rotation[s, i, j]) ** 2
        if kinds[s] == PLANE and turned != 0.0:
            return False
        fallen = moved + math.sqrt(shift) + math.sqrt(turned) * rbound[s]
        if not clearance[s] - fallen >= reach[s]:  # NaN: not clear
            return False
    return True
