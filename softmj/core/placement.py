"""Where a soft body sits in the world: a rigid placement of its rest frame (pure geometry).

A point x of the body (core coordinates, shape (dim,)) is at the world position

    X = position + R @ E @ x,

with R a rotation (3, 3) and E the embedding of the core frame in 3D: the identity for 3D
bodies, and for 2D bodies E = [[1, 0], [0, 0], [0, 1]], so core x -> world x and core y ->
world z: a 2D body lives in the world x-z plane at y = position[1] (rotated by R, which for 2D
bodies must keep that plane, i.e. be a rotation about world y). Forces map like directions:
a core force f is the world force R @ E @ f. A 2D body's volumes already include its thickness,
so its core forces are total forces [N], not forces per unit thickness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from softmj.errors import ContactError

#: Orthonormality tolerance for a rotation matrix.
ROTATION_TOL = 1e-9

_EMBED_2D = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])


def rotation_about(axis: object, angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) by `angle` [rad] about the unit direction `axis` (3,)."""
    a = np.asarray(axis, float)
    norm = np.linalg.norm(a)
    if a.shape != (3,) or not np.isfinite(norm) or norm == 0.0:
        raise ContactError(f"rotation axis must be a non-zero 3-vector, got {axis!r}")
    return rodrigues(a / norm, float(angle))


def rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    """I + sin(angle) K + (1 - cos(angle)) K K, K the cross-product matrix of the unit
    `axis` (3,): the rotation (3, 3) by `angle` [rad] about it (unchecked)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    square = K[:, :1] * K[0] + K[:, 1:2] * K[1] + K[:, 2:] * K[2]  # K K, summed in order
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * square


@dataclass(frozen=True, kw_only=True)
class Placement:
    """Pose of a soft body's rest frame in the world.

    Attributes:
        dim: the body's dimension, 2 or 3.
        position: world position of the core origin [m], shape (3,).
        rotation: world rotation of the core frame, shape (3, 3); for 2D bodies a rotation
            about world y (it must keep the x-z plane).
    """

    dim: int
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    embed: np.ndarray = field(init=False, repr=False)
    frame: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.dim not in (2, 3):
            raise ContactError(f"placement dim must be 2 or 3, got {self.dim!r}")
        position = np.array(self.position, dtype=float)
        rotation = np.array(self.rotation, dtype=float)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ContactError(f"placement position must be 3 finite numbers, got {position!r}")
        if rotation.shape != (3, 3) or not np.all(np.isfinite(rotation)):
            raise ContactError(
                f"placement rotation must be a finite (3, 3) array, got {rotation!r}"
            )
        orthogonal = np.abs(rotation.T @ rotation - np.eye(3)).max() <= ROTATION_TOL
        if not orthogonal or np.linalg.det(rotation) <= 0.0:
            raise ContactError(f"placement rotation must be a proper rotation, got {rotation!r}")
        if self.dim == 2 and np.abs(rotation[:, 1] - [0.0, 1.0, 0.0]).max() > ROTATION_TOL:
            raise ContactError(
                f"a 2D body's rotation must be about world y (keep the x-z plane), got {rotation!r}"
            )
        embed = np.eye(3) if self.dim == 3 else _EMBED_2D.copy()
        frame = rotation @ embed
        for name, value in (("position", position), ("rotation", rotation), ("embed", embed)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        frame.setflags(write=False)
        object.__setattr__(self, "frame", frame)

    @classmethod
    def planar(cls, x: float = 0.0, z: float = 0.0, y: float = 0.0, angle: float = 0.0):
        """A 2D body in the x-z plane, core origin at world (x, y, z), turned `angle` [rad]
        about world y (positive turns core x towards world -z, MuJoCo's right-hand rule)."""
        return cls(dim=2, position=np.array([x, y, z]), rotation=rotation_about([0, 1, 0], angle))

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """World positions [m], shape (n, 3), of core points, shape (n, dim)."""
        return self.position + np.asarray(points, float) @ self.frame.T

    def vectors_to_world(self, vectors: np.ndarray) -> np.ndarray:
        """World vectors (forces, velocities), shape (n, 3), of core vectors, shape (n, dim)."""
        return np.asarray(vectors, float) @ self.frame.T

    def to_body(self, points: np.ndarray) -> np.ndarray:
        """Core coordinates, shape (n, dim), of world points, shape (n, 3) (2D: projected)."""
        return (np.asarray(points, float) - self.position) @ self.frame

    def vectors_to_body(self, vectors: np.ndarray) -> np.ndarray:
        """Core components, shape (n, dim), of world vectors, shape (n, 3) (2D: projected)."""
        return np.asarray(vectors, float) @ self.frame

    def gravity(self, world_gravity: np.ndarray) -> np.ndarray:
        """The world gravity [m/s^2], shape (3,), in core components, shape (dim,)."""
        return np.asarray(world_gravity, float) @ self.frame
