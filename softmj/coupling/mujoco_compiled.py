"""MuJoCo side's per-step work on MjData's arrays, compiled (numba).

Each function computes what its numpy twin in softmj.coupling.mujoco_side computes (the same
name with `_numpy`), in one compiled pass: `frame_motion` reads the geoms' and grasping
fingers' poses and velocities (twice a coupling step), `write_rows` writes softmj's wrenches to
xfrc_applied (once a step), `settled` checks the state after each mj_step. On the few bodies
and frames of a coupling step numpy's per-call overhead made each 5 to 10 times slower (about
5 to 7 us a call against under 1 us; 0.025 ms a step of bench cosim's 0.3 ms for the last
two); tests/test_detect_kernels.py and tests/test_mujoco_kernels.py compare the twins.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: MjData's arrays (C order) and the frames' ids and bodies, writable or not (a detector's
#: are read-only): one signature, compiled once.
_ARRAY = numba.types.Array(numba.float64, 2, "C", readonly=True)
_INDICES = numba.types.Array(numba.int64, 1, "C", readonly=True)


@numba.njit((_ARRAY, _ARRAY, _ARRAY, _ARRAY, _INDICES, _INDICES, _INDICES), cache=True)
def frame_motion(
    xpos: np.ndarray,
    xmat: np.ndarray,
    cvel: np.ndarray,
    com: np.ndarray,
    roots: np.ndarray,
    ids: np.ndarray,
    bodies: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Position, axes (3, 3), angular and linear velocity of frames ids[i] (of xpos, xmat: geoms'
    or bodies') on bodies[i]: cvel[b] = [w, v] is the velocity about com[roots[b]] (MuJoCo's
    cvel), so the origin p moves at v + w x (p - com)."""
    g = ids.size
    position, rotation = np.empty((g, 3)), np.empty((g, 3, 3))
    angular, linear = np.empty((g, 3)), np.empty((g, 3))
    for i in range(g):
        b, p, c = bodies[i], xpos[ids[i]], com[roots[bodies[i]]]
        for r in range(3):
            position[i, r] = p[r]
            for q in range(3):
                rotation[i, r, q] = xmat[ids[i], 3 * r + q]
        wx, wy, wz = cvel[b, 0], cvel[b, 1], cvel[b, 2]
        rx, ry, rz = p[0] - c[0], p[1] - c[1], p[2] - c[2]
        angular[i, 0], angular[i, 1], angular[i, 2] = wx, wy, wz
        linear[i, 0] = cvel[b, 3] + (wy * rz - wz * ry)
        linear[i, 1] = cvel[b, 4] + (wz * rx - wx * rz)
        linear[i, 2] = cvel[b, 5] + (wx * ry - wy * rx)
    return position, rotation, angular, linear


@numba.njit(cache=True)
def settled(qpos: np.ndarray, qvel: np.ndarray, counts: np.ndarray, watched: np.ndarray) -> bool:
    """True if qpos and qvel are finite and none of the `watched` warnings was counted."""
    for i in range(watched.size):
        if counts[watched[i]] != 0:
            return False
    total = 0.0
    for i in range(qpos.size):
        total += qpos[i]
    for i in range(qvel.size):
        total += qvel[i]
    return math.isfinite(total) or bool(np.isfinite(qpos).all() and np.isfinite(qvel).all())


@numba.njit(cache=True)
def write_rows(
    xfrc: np.ndarray, wrenches: np.ndarray, last_rows: np.ndarray, rows: np.ndarray
) -> bool:
    """xfrc[b] = wrenches[b] for the rows b that are nonzero now (rows[b], set here) or were
    last time (last_rows[b]); False, writing nothing, if a wrench is not finite."""
    for b in range(wrenches.shape[0]):
        for j in range(6):
            if not math.isfinite(wrenches[b, j]):
                return False
    for b in range(wrenches.shape[0]):
        rows[b] = False
        for j in range(6):
            rows[b] = rows[b] or wrenches[b, j] != 0.0
        if rows[b] or last_rows[b]:
            for j in range(6):
                xfrc[b, j] = wrenches[b, j]
    return True
