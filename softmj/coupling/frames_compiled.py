"""Poses and velocities of MuJoCo frames from MjData's arrays, compiled (numba).

`frame_motion` computes what softmj.coupling.mujoco_side.frame_motion_numpy computes, in one
compiled pass. A coupling step reads the geoms' and the grasping fingers' frames this way
every step (a few frames: numpy's per-call overhead, about 7 us a call against under 1 us, was
a sizeable part of detection's time per step); tests/test_detect_kernels.py compares the two.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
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
