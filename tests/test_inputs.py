"""Every bad input is refused with a softmj error whose message names the field and the value."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from softmj import (
    Body,
    ConstraintError,
    ContactError,
    Elastic,
    GeneralizedMaxwell,
    KelvinVoigt,
    LamePair,
    Material,
    MaterialError,
    Maxwell,
    Mesh,
    MeshError,
    Placement,
    Simulation,
    SoftMJError,
    SolverError,
    Spring,
    StandardLinearSolid,
    ThreeElement,
    rectangle,
    rotation_about,
)
from softmj.core.contact import ContactSet
from softmj.core.integrators import Implicit

NAN, INF = math.nan, math.inf
MESH = rectangle(0.1, 0.1, 3, 3)  # nodes 0..8, bottom row 0, 1, 2
GOOD = ThreeElement(E=1e6, c1=40.0, c2=2e6, nu=0.48)


def body(**changes) -> Body:
    options = dict(mesh=MESH, material=GOOD, density=1000.0, thickness=0.01)
    options.update(changes)
    return Body(**options)


def sim(**changes):
    return Simulation(body(), dt=1e-3, **changes)


def supported(**changes):
    s = sim(**changes)
    s.fix("base", [0, 1, 2])
    return s


def refuses(action: Callable[[], object], error: type[SoftMJError], *fragments: str) -> str:
    """Run `action`, expect `error`, and check every fragment appears in the message."""
    with pytest.raises(error) as caught:
        action()
    message = str(caught.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


# Materials -------------------------------------------------------------------------------


@pytest.mark.parametrize("nu", [0.5, 0.7, -1.0, -1.5, NAN, INF])
@pytest.mark.parametrize(
    "preset",
    [
        lambda nu: Elastic(1e6, nu),
        lambda nu: KelvinVoigt(1e6, 10.0, nu),
        lambda nu: Maxwell(1e6, 10.0, nu),
        lambda nu: ThreeElement(1e6, 40.0, 2e6, nu),
        lambda nu: StandardLinearSolid(1e5, 1e6, 1e3, nu),
        lambda nu: GeneralizedMaxwell(1e5, [(1e6, 0.1)], nu),
    ],
    ids=["Elastic", "KelvinVoigt", "Maxwell", "ThreeElement", "SLS", "GeneralizedMaxwell"],
)
def test_poisson_ratio_outside_the_open_interval(preset, nu):
    refuses(lambda: preset(nu), MaterialError, "nu must be in (-1, 0.5)", f"got {nu!r}")


@pytest.mark.parametrize("value", [0.0, -1.0, NAN, INF, -INF])
@pytest.mark.parametrize(
    ("name", "make"),
    [
        ("E", lambda x: Elastic(x, 0.3)),
        ("E", lambda x: Maxwell(x, 10.0, 0.3)),
        ("c", lambda x: KelvinVoigt(1e6, x, 0.3)),
        ("c", lambda x: Maxwell(1e6, x, 0.3)),
        ("c1", lambda x: ThreeElement(1e6, x, 2e6, 0.3)),
        ("c2", lambda x: ThreeElement(1e6, 40.0, x, 0.3)),
        ("E_inf", lambda x: StandardLinearSolid(x, 1e6, 1e3, 0.3)),
        ("E1", lambda x: StandardLinearSolid(1e5, x, 1e3, 0.3)),
        ("E of term 0", lambda x: GeneralizedMaxwell(1e5, [(x, 0.1)], 0.3)),
        ("tau of term 1", lambda x: GeneralizedMaxwell(1e5, [(1e6, 0.1), (1e6, x)], 0.3)),
    ],
)
def test_non_positive_or_non_finite_moduli(name, make, value):
    bound = "finite" if not math.isfinite(value) else "> 0"
    refuses(lambda: make(value), MaterialError, f"{name} must be", bound, repr(value))


@pytest.mark.parametrize(("lam", "mu"), [(NAN, 1.0), (1.0, INF), (1.0, 0.0), (-10.0, 1.0)])
def test_lame_pair_refused(lam, mu):
    refuses(lambda: Material((Spring(k=LamePair(lam=lam, mu=mu)),)), MaterialError, "Lamé")


@pytest.mark.parametrize("value", [0.0, -1000.0, NAN, INF])
def test_density_must_be_positive_and_finite(value):
    refuses(lambda: body(density=value), MaterialError, "density", repr(value))
    refuses(lambda: body(density={0: value}), MaterialError, "density of region 0", repr(value))


@pytest.mark.parametrize("value", [0.0, -0.01, NAN, INF])
def test_thickness_must_be_positive_and_finite(value):
    refuses(lambda: body(thickness=value), MaterialError, "thickness", repr(value))


def test_material_missing_for_a_region():
    layered = MESH.with_regions(np.arange(MESH.n_cells) % 2)
    refuses(lambda: body(mesh=layered, material={0: GOOD}), MaterialError, "regions [1]")


# Meshes ------------------------------------------------------------------------------------


def test_inverted_triangle():
    refuses(
        lambda: Mesh(points=[[0, 0], [1, 0], [0, 1]], cells=[[0, 2, 1]]),
        MeshError,
        "inverted",
        "[0]",
    )


def test_inverted_tetrahedron():
    points = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    refuses(lambda: Mesh(points=points, cells=[[0, 2, 1, 3]]), MeshError, "inverted")


@pytest.mark.parametrize(
    ("points", "cells"),
    [
        ([[0, 0], [1, 0], [2, 0]], [[0, 1, 2]]),  # collinear
        ([[0, 0], [1, 0], [0, 1]], [[0, 1, 1]]),  # repeated node
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2, 3]]),  # flat tet
    ],
    ids=["collinear", "repeated-node", "flat-tet"],
)
def test_degenerate_element(points, cells):
    refuses(lambda: Mesh(points=points, cells=cells), MeshError, "degenerate", "[0]")


def test_degenerate_element_index_is_named():
    points = np.vstack([MESH.points, [[0.2, 0.0]]])  # node 9 on the line through nodes 1, 2
    cells = np.vstack([MESH.cells, [[1, 2, 9]]])
    refuses(lambda: Mesh(points=points, cells=cells), MeshError, f"[{MESH.n_cells}]")


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_non_finite_mesh_points(bad):
    points = MESH.points.copy()
    points[4, 1] = bad
    refuses(lambda: Mesh(points=points, cells=MESH.cells), MeshError, "finite", "[[4, 1]]")


def test_non_finite_generator_sizes():
    refuses(lambda: rectangle(NAN, 0.1, 3, 3), MeshError, "width", "nan")
    refuses(lambda: rectangle(0.1, INF, 3, 3), MeshError, "height", "inf")


@pytest.mark.parametrize("bad", [NAN, INF, 1.5])
def test_non_finite_or_fractional_region_tags(bad):
    regions = np.zeros(MESH.n_cells)
    regions[3] = bad
    refuses(lambda: MESH.with_regions(regions), MeshError, "regions")


# Constraints -------------------------------------------------------------------------------


@pytest.mark.parametrize("node", [9, 1000, -1])
def test_constraint_on_unknown_node(node):
    refuses(lambda: sim().fix("pin", [node]), ConstraintError, "'pin'", f"[{node}]", "0..8")
    path = ([0.0, 1.0], [0.0, 1.0])
    refuses(lambda: sim().prescribe("drive", [node], path), ConstraintError, f"[{node}]")


def test_load_on_unknown_node():
    refuses(lambda: sim().add_load("poke", [42], [[1.0, 0.0]]), ConstraintError, "'poke'", "[42]")


def test_constraint_on_unknown_component():
    refuses(lambda: sim().fix("pin", [4], components=(2,)), ConstraintError, "(2,)", "0..1")


@pytest.mark.parametrize(
    ("first", "second"),
    [
        ({}, {}),  # both forever
        ({"end": 1.0}, {"start": 0.5}),  # overlap on [0.5, 1)
        ({"start": 0.2, "end": 0.4}, {"start": 0.0, "end": 1.0}),  # nested
    ],
    ids=["always", "overlapping", "nested"],
)
def test_conflicting_constraints_on_one_dof(first, second):
    s = sim()
    s.fix("base", [0, 1, 2], **first)
    path = ([0.0, 1.0], [0.0, 0.01])
    message = refuses(
        lambda: s.prescribe("lift", [2], path, components=(1,), **second),
        ConstraintError,
        "'base'",
        "'lift'",
        "node 2 component 1",
        "overlapping",
    )
    assert "lift" not in s.problem.constraints.constraints, message  # refused, not half-added


def test_same_dof_in_disjoint_windows_is_fine():
    s = sim()
    s.fix("base", [0, 1, 2], end=0.5)
    s.prescribe("lift", [2], ([0.5, 1.0], [0.0, 0.01]), components=(1,), start=0.5)
    s.run(0.01)


@pytest.mark.parametrize(("start", "end"), [(NAN, 1.0), (1.0, 0.5), (1.0, 1.0), (INF, INF)])
def test_constraint_window_must_be_ordered(start, end):
    refuses(lambda: sim().fix("pin", [4], start=start, end=end), ConstraintError, "start < end")


# NaN and inf in time-dependent input ------------------------------------------------------


@pytest.mark.parametrize("bad", [NAN, INF])
def test_non_finite_path_table(bad):
    refuses(
        lambda: sim().prescribe("drive", [8], ([0.0, 1.0], [[0.0, 0.0], [bad, 0.0]])),
        ConstraintError,
        "path values must be finite",
        "[[1, 0]]",
    )
    refuses(
        lambda: sim().prescribe("drive", [8], ([0.0, bad], [0.0, 0.01])),
        ConstraintError,
        "path times must be finite",
    )


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_non_finite_path_function_stops_the_step(bad):
    s = supported()
    s.prescribe("drive", [8], lambda t: [0.0, bad])
    refuses(s.step, ConstraintError, "non-finite", "t=0")


@pytest.mark.parametrize("bad", [NAN, INF])
def test_non_finite_nodal_load(bad):
    refuses(
        lambda: sim().add_load("poke", [8], [[0.0, bad]]),
        SolverError,
        "'poke'",
        "must be finite",
        "[[0, 1]]",
    )
    s = supported()
    s.add_load("shake", [8], lambda t: [[bad, 0.0]])
    refuses(s.step, SolverError, "non-finite", "t=0")


def test_nodal_load_of_the_wrong_shape():
    s = supported()
    refuses(lambda: s.add_load("poke", [7, 8], [[1.0, 0.0, 0.0]]), SoftMJError, "'poke'")


@pytest.mark.parametrize("gravity", [(0.0, NAN), (INF, 0.0)])
def test_non_finite_gravity(gravity):
    refuses(lambda: sim(gravity=gravity), SolverError, "gravity must be finite")


def test_gravity_of_the_wrong_dimension():
    refuses(lambda: sim(gravity=(0.0, 0.0, -9.81)), SolverError, "gravity", "(2,)", "(3,)")


@pytest.mark.parametrize("dt", [0.0, -1e-3, NAN, INF])
def test_bad_time_step(dt):
    bound = "finite" if not math.isfinite(dt) else "> 0"
    refuses(lambda: Simulation(body(), dt=dt), SolverError, "dt must be", bound, repr(dt))


@pytest.mark.parametrize("alpha", [0.0, -1.0, NAN, INF])
def test_bad_baumgarte_constant(alpha):
    refuses(lambda: sim(alpha=alpha), SolverError, "alpha", repr(alpha))


def test_run_until_nan():
    refuses(lambda: supported().run(NAN), SoftMJError, "until")


# Integrators and solvability --------------------------------------------------------------


@pytest.mark.parametrize("name", ["euler", "Implicit", "", None])
def test_unknown_integrator_lists_the_valid_names(name):
    message = refuses(lambda: sim(integrator=name), SolverError, f"unknown integrator {name!r}")
    for valid in ("implicit", "trapezoid", "symplectic_euler", "rk4", "radau", "bdf"):
        assert repr(valid) in message


@pytest.mark.parametrize("theta", [0.0, 0.49, 1.01, 2.0, NAN])
def test_theta_outside_half_to_one(theta):
    refuses(lambda: Implicit(theta=theta), SolverError, "theta must be in [0.5, 1]", repr(theta))


@pytest.mark.parametrize("theta", [0.5, 0.75, 1.0])
def test_theta_inside_is_accepted(theta):
    assert Implicit(theta=theta).theta == theta


def test_unknown_record_field():
    refuses(lambda: supported().run(0.01, record=("pressure",)), SolverError, "'pressure'", "'u'")


SUPPORTS = {"none": (), "one-node": ([0], None), "one-node-and-a-roller": ([0, 1], (1,))}


@pytest.mark.parametrize("supports", list(SUPPORTS))
@pytest.mark.parametrize(
    "material",
    [
        Elastic(1e6, 0.3),
        KelvinVoigt(1e6, 10.0, 0.3),
        Maxwell(1e6, 1e3, 0.3),
        pytest.param(GOOD, id="ThreeElement"),
    ],
    ids=lambda m: m.name,
)
def test_quasi_static_body_without_enough_supports_is_singular(material, supports):
    s = Simulation(body(material=material), dt=1e-3, inertia=False)
    if SUPPORTS[supports]:
        nodes, components = SUPPORTS[supports]
        s.fix("pin", nodes, components=components)
    refuses(s.step, SolverError, "singular", "supports")


def test_quasi_static_body_with_supports_steps():
    s = Simulation(body(material=Elastic(1e6, 0.3)), dt=1e-3, inertia=False)
    s.fix("base", [0, 1, 2])
    s.add_load("pull", [7], [[0.0, 1.0]])
    assert np.isfinite(s.step().u).all()


# Contact geometry: the core's own error, not the coupling's --------------------------------


def test_placement_refusals_are_contact_errors_naming_the_value():
    refuses(lambda: Placement(dim=4), ContactError, "dim must be 2 or 3", "4")
    refuses(lambda: Placement(dim=3, position=[0.0, NAN, 0.0]), ContactError, "position")
    refuses(lambda: Placement(dim=3, rotation=np.diag([1.0, 1.0, -1.0])), ContactError, "proper")
    turned = rotation_about([1, 0, 0], 0.3)
    refuses(lambda: Placement(dim=2, rotation=turned), ContactError, "about world y")
    refuses(lambda: rotation_about([0, 0, 0], 1.0), ContactError, "non-zero 3-vector", "[0, 0, 0]")


def test_contact_set_refusals_are_contact_errors():
    good = dict(
        nodes=[0],
        normal=[[0.0, 1.0]],
        gap=[0.0],
        obstacle_velocity=np.zeros((1, 2)),
        friction=[0.1],
        obstacle=[0],
    )
    assert ContactSet(**good).size == 1
    refuses(lambda: ContactSet(**{**good, "friction": [-0.1]}), ContactError, "friction")
    refuses(lambda: ContactSet(**{**good, "gap": [INF]}), ContactError, "gap")
