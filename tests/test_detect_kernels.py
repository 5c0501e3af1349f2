"""The contact search against the definitions it implements, and its compiled kernel against
its numpy twin.

`find_candidates` (softmj.coupling.detect) must give exactly what its docstring defines, written
here in plain numpy on top of the public signed distances: speed-grown margin per geom, nodes
closer than it (ellipsoids: within their grown bounding sphere), normals from the obstacle into
the body in the core frame (2D: in-plane part renormalized, mostly out-of-plane ones dropped),
surface velocity v + w x (x - origin), friction max(geom, body), geom by geom then node by node.
The compiled pair search (softmj.core.detection_compiled, for shapes without hulls) must give
what the numpy one (softmj.core.detection.search_pairs) gives, to round-off, on random shapes of
every primitive kind, moving, in 2D and 3D; and so must the compiled clearance check and the
compiled reading of MuJoCo frames' motion (softmj.coupling.mujoco_compiled). This
also guards against a stale numba cache: the compiled kernels embed softmj.core.shapes' kind
codes, and the cache is keyed on the modules that import numba only.

The primitives' tie rules (centre of a sphere, axis of a capsule or cylinder, interior of a box,
centre of an ellipsoid) and per-point sizes are checked on the public functions.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from softmj.core import detection_compiled
from softmj.core.detection import (
    Clearance,
    ShapeMotion,
    ShapeTable,
    bounding_radius,
    clear_since,
    search_pairs,
    stays_clear,
)
from softmj.core.placement import Placement, rotation_about
from softmj.core.shapes import (
    KINDS,
    Hull,
    box_distance,
    capsule_distance,
    convex_hull_distance,
    cylinder_distance,
    ellipsoid_distance,
    signed_distance,
    sphere_distance,
)
from softmj.coupling.detect import MIN_IN_PLANE, GeomStates, find_candidates
from softmj.coupling.mujoco_side import GeomInfo, frame_motion, frame_motion_numpy


class GeomState(NamedTuple):
    """One geom's pose and velocity (a row of GeomStates) and its bounding radius (GeomInfo)."""

    position: np.ndarray
    rotation: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    rbound: float


def _stacked(states: list[GeomState]) -> GeomStates:
    columns = list(zip(*states, strict=True))[:4]
    return GeomStates(*(np.array(column, dtype=float) for column in columns))


def _geom(rng: np.random.Generator, kind: str, slot: int) -> tuple[GeomInfo, GeomState]:
    """A random geom of this kind near the origin, turned and moving."""
    size = rng.uniform(0.01, 0.04, 3)
    hull = Hull.of(rng.normal(size=(12, 3)) * 0.03) if kind == "convex" else None
    rbound = {"plane": 0.0, "sphere": size[0], "capsule": size[0] + size[1]}.get(
        kind, float(np.linalg.norm(size)) if hull is None else 0.1
    )
    friction = float(rng.uniform(0.1, 1.0))
    info = GeomInfo(slot, f"g{slot}", kind, size, friction, slot, rbound, hull)
    rotation = rotation_about(rng.normal(size=3), rng.uniform(0, np.pi))
    state = GeomState(
        rng.normal(size=3) * 0.02, rotation, rng.normal(size=3), rng.normal(size=3) * 5, rbound
    )
    return info, state


def _expected(placement, positions, velocities, nodes, geoms, states, margin, dt, friction):
    """`find_candidates` as its docstring defines it, in numpy: (nodes, obstacle, gap, normal,
    velocity, friction) of the candidates."""
    world = placement.to_world(positions[nodes])
    speed = np.linalg.norm(velocities[nodes], axis=1).max()
    rows = []
    for slot, (geom, state) in enumerate(zip(geoms, states, strict=True)):
        reach = margin + 2 * dt * (
            np.linalg.norm(state.linear) + np.linalg.norm(state.angular) * state.rbound + speed
        )
        offset = world - state.position
        local = offset @ state.rotation
        if geom.kind == "convex":
            gap, normal = convex_hull_distance(geom.hull, local)
        else:
            gap, normal = signed_distance(geom.kind, geom.size, local)
        near = gap < reach
        if geom.kind == "ellipsoid":
            near &= np.linalg.norm(offset, axis=1) < state.rbound + reach
        normal = placement.vectors_to_body(normal @ state.rotation.T)
        if placement.dim == 2:
            length = np.linalg.norm(normal, axis=1)
            near &= length >= MIN_IN_PLANE
            normal = normal / np.maximum(length, 1e-300)[:, None]
        velocity = placement.vectors_to_body(state.linear + np.cross(state.angular, offset))
        mu = geom.friction if friction is None else max(geom.friction, friction)
        for a in np.flatnonzero(near):
            rows.append((nodes[a], slot, gap[a], normal[a], velocity[a], mu))
    return [np.array(column) for column in zip(*rows, strict=True)]


@pytest.mark.parametrize("dim", [2, 3])
def test_candidates_match_their_definition_for_every_kind(dim: int) -> None:
    rng = np.random.default_rng(dim)
    seen = set()
    for trial in range(60):
        if dim == 2:
            placement = Placement.planar(y=rng.normal() * 0.01, angle=rng.uniform(-3, 3))
        else:
            placement = Placement(dim=3, rotation=rotation_about(rng.normal(size=3), 1.0))
        positions = rng.normal(size=(120, dim)) * 0.03
        velocities = rng.normal(size=(120, dim)) * 0.1
        nodes = rng.permutation(120)[:80]
        kinds = [KINDS[(trial + i) % len(KINDS)] for i in range(3)]
        geoms, states = zip(*(_geom(rng, kind, i) for i, kind in enumerate(kinds)), strict=True)
        friction = None if trial % 2 else 0.6
        args = (placement, positions, velocities, nodes, list(geoms))
        found = find_candidates(*args, _stacked(list(states)), 2e-3, 1e-3, friction)
        expected = _expected(*args, list(states), 2e-3, 1e-3, friction)
        if not expected:
            assert found.size == 0
            continue
        nodes_, obstacle, gap, normal, velocity, mu = expected
        np.testing.assert_array_equal(found.nodes, nodes_)
        np.testing.assert_array_equal(found.obstacle, obstacle)
        np.testing.assert_allclose(found.gap, gap, rtol=0, atol=1e-15)
        np.testing.assert_allclose(found.normal, normal, rtol=0, atol=1e-9)
        np.testing.assert_allclose(found.obstacle_velocity, velocity, rtol=0, atol=1e-14)
        np.testing.assert_array_equal(found.friction, mu)
        seen.update(kinds[o] for o in obstacle)
    assert seen == set(KINDS)


def _equal(found: tuple[np.ndarray, np.ndarray], distance: list, normal: list) -> None:
    np.testing.assert_array_equal(found[0], distance)
    np.testing.assert_array_equal(found[1], normal)


def test_primitive_ties_take_the_documented_choice() -> None:
    centre = np.zeros((1, 3))
    _equal(sphere_distance(0.5, centre), [-0.5], [[0, 0, 1]])
    _equal(capsule_distance(0.25, 0.5, np.array([[0.0, 0.0, 0.375]])), [-0.25], [[1, 0, 0]])
    # Box interior: the first face reaching max(q), sign +1 at a zero coordinate.
    cube = box_distance(np.full(3, 0.5), np.array([[0.0, 0.0, 0.0], [0.25, -0.25, 0.25]]))
    _equal(cube, [-0.5, -0.25], [[1, 0, 0], [1, 0, 0]])
    _equal(
        box_distance(np.array([0.25, 0.5, 0.75]), np.array([[0.0, -0.375, 0.625]])),
        [-0.125],
        [[0, -1, 0]],
    )
    # Cylinder: radial +x on the axis; the side wins an interior tie with a cap.
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.25, -0.25], [0.0, 0.0, -0.25]])
    _equal(
        cylinder_distance(0.5, 0.5, points),
        [-0.5, -0.25, -0.25],
        [[1, 0, 0], [0, 1, 0], [0, 0, -1]],
    )
    # Ellipsoid centre: -min(a) along the first shortest axis.
    _equal(ellipsoid_distance(np.array([0.75, 0.25, 0.25]), centre), [-0.25], [[0, 1, 0]])


def test_per_point_sizes_equal_one_call_per_point() -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(size=(50, 3)) * 0.1
    radius, half, halves = rng.uniform(0.01, 0.1, 50), rng.uniform(0.01, 0.1, 50), 0.01 + points**2
    cases = [
        (sphere_distance(radius, points), lambda i: sphere_distance(radius[i], points[i : i + 1])),
        (
            capsule_distance(radius, 0.05, points),
            lambda i: capsule_distance(radius[i], 0.05, points[i : i + 1]),
        ),
        (
            cylinder_distance(radius, half, points),
            lambda i: cylinder_distance(radius[i], half[i], points[i : i + 1]),
        ),
        (box_distance(halves, points), lambda i: box_distance(halves[i], points[i : i + 1])),
    ]
    for (distance, normal), one in cases:
        for i in range(len(points)):
            d, n = one(i)
            assert distance[i] == d[0]
            np.testing.assert_array_equal(normal[i], n[0])


@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_pair_search_equals_its_numpy_twin(dim: int) -> None:
    rng = np.random.default_rng(10 + dim)
    primitives = [kind for kind in KINDS if kind != "convex"]
    hits = 0
    for trial in range(40):
        kinds = [primitives[(trial + i) % len(primitives)] for i in range(4)]
        sizes = rng.uniform(0.01, 0.04, (4, 3))
        table = ShapeTable.of(
            kinds,
            sizes,
            rng.uniform(0.1, 1.0, 4),
            [bounding_radius(kind, size) for kind, size in zip(kinds, sizes, strict=True)],
            [None] * 4,
        )
        rotation = np.array([rotation_about(rng.normal(size=3), rng.uniform(0, 3)) for _ in kinds])
        motion = ShapeMotion(
            rng.normal(size=(4, 3)) * 0.02,
            rotation,
            rng.normal(size=(4, 3)),
            rng.normal(size=(4, 3)),
        )
        points, moving = rng.normal(size=(150, 3)) * 0.03, rng.normal(size=(150, dim))
        margin, dt = rng.uniform(1e-3, 3e-3), 1e-3
        frame = np.eye(3) if dim == 3 else rotation_about(rng.normal(size=3), 1.0)[:, :2]
        expected = search_pairs(table, motion, points, moving, margin, dt, frame)
        found = detection_compiled.search_pairs(
            points,
            moving,
            motion.position,
            motion.rotation,
            motion.linear,
            motion.angular,
            table.kinds,
            table.sizes,
            table.lower,
            table.upper,
            table.rbound,
            margin,
            dt,
            frame.copy(),
            MIN_IN_PLANE,
        )
        for name, a, b, tol in zip(
            ("slots", "node", "gap", "normal", "velocity", "clearance"),
            found,
            expected,
            (0, 0, 1e-15, 1e-12, 1e-13, 1e-15),
            strict=True,
        ):
            np.testing.assert_allclose(a, b, rtol=0, atol=tol, err_msg=name)
        hits += found[0].size
    assert hits > 100


def test_compiled_clearance_check_equals_its_numpy_twin() -> None:
    """`stays_clear` (compiled) and `clear_since` (numpy) agree, both ways, on random moves of
    random nodes and shapes (planes turned or not), and when the nodes are not those cleared."""
    rng = np.random.default_rng(7)
    outcomes = []
    for trial in range(200):
        kinds = [KINDS[(trial + i) % (len(KINDS) - 1)] for i in range(3)]
        sizes = rng.uniform(0.01, 0.04, (3, 3))
        table = ShapeTable.of(
            kinds,
            sizes,
            np.ones(3),
            [bounding_radius(kind, size) for kind, size in zip(kinds, sizes, strict=True)],
            [None] * 3,
        )
        axes = np.array([rotation_about(rng.normal(size=3), rng.uniform(0, 3)) for _ in kinds])
        then = ShapeMotion(rng.normal(size=(3, 3)), axes, np.zeros((3, 3)), np.zeros((3, 3)))
        nodes, points = rng.permutation(50)[:30], rng.normal(size=(30, 3))
        clearance = Clearance(rng.uniform(0.0, 0.05, 3), nodes, points, then)
        scale = 10.0 ** rng.uniform(-5, -2)
        turn = rotation_about(rng.normal(size=3), scale) if trial % 3 else np.eye(3)
        now = ShapeMotion(
            then.position + rng.normal(size=(3, 3)) * scale,
            turn @ then.rotation,
            rng.normal(size=(3, 3)) * scale * 100,
            rng.normal(size=(3, 3)) * scale * 100,
        )
        moved = points + rng.normal(size=points.shape) * scale
        same = nodes if trial % 7 else nodes[::-1].copy()
        moving = rng.normal(size=(30, 3)) * scale * 100
        args = (clearance, table, now, same, moved, moving, 1e-3, 1e-3)
        expected = clear_since(*args)
        assert stays_clear(*args) == expected
        outcomes.append(expected)
    assert 20 < sum(outcomes) < 180


def test_compiled_frame_motion_equals_its_numpy_twin() -> None:
    rng = np.random.default_rng(3)
    nbody, nframe = 6, 9
    xpos, xmat = rng.normal(size=(nframe, 3)), rng.normal(size=(nframe, 9))
    cvel, com = rng.normal(size=(nbody, 6)), rng.normal(size=(nbody, 3))
    roots = np.array([0, 1, 1, 3, 3, 3], dtype=np.int64)
    ids, bodies = rng.permutation(nframe)[:5], rng.integers(0, nbody, 5)
    args = (xpos, xmat, cvel, com, roots, ids, bodies)
    for found, expected in zip(frame_motion(*args), frame_motion_numpy(*args), strict=True):
        np.testing.assert_allclose(found, expected, rtol=0, atol=1e-15)
