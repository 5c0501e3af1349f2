"""Signorini and Coulomb checked on the velocities a step ended with (`contact_check`).

Expected values: on hand-made contacts against the plane z = 0 each condition's violation
is the closed form of its definition (module docstring of softmj.core.contact_check: a
gap rate of -0.1 m/s on a velocity scale of 0.5 m/s is a penetration of 0.2, and so on,
worked out beside each case). On stepped bodies the conditions are the complementarity
conditions themselves (zero), held to a stated tolerance above the solves' own: the
contact solve's residual is below rtol = 1e-10 of its velocity scale, the scale V the check
uses, for linear bodies, whose step velocity is exactly the solve's prediction
w_free + R f (tolerance 1e-8); a corotational step's velocities match the solve's
prediction to MATCH_RTOL = 1e-8 of the body's largest speed or SETTLED_SIZES = 1e-10 body
sizes over the step, about 2e-7 of V for a cube settling on a table (tolerance 1e-6, the
coupled grasp's contact rtol too).
"""

from __future__ import annotations

import numpy as np
import pytest

from softmj import Body, Elastic, KelvinVoigt, Simulation, box, rectangle
from softmj.core.contact import ContactSet
from softmj.core.contact_check import Violations, violations
from softmj.core.integrators.context import StepContext
from softmj.core.obstacles import ObstacleContact, StaticObstacle
from softmj.coupling import CoSimulation, Phase, ScenarioRunner
from softmj.demos.grasp_lift_3d import LIFT, SQUEEZE, build, scenario
from softmj.demos.grasp_turn_3d import TURN_TIME
from softmj.errors import ContactError

G = 9.81
DT = 1e-3
ROT_Y_90 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # local z -> world +x


# The checker on hand-made contacts -------------------------------------------------------------


def three_contacts(gap1: float = 2e-4) -> tuple[ContactSet, np.ndarray, np.ndarray, np.ndarray]:
    """Nodes 0, 1, 2 of a 4-node body on the still plane z = 0 (mu = 0.5), with forces and
    velocities that meet every condition: node 0 sticks inside its cone (|p_t| = 0.3 <
    0.5 p_n), node 1 approaches from 0.2 mm (rate 0.2 m/s) at 0.1 m/s and stays apart
    with no force, node 2 slides along +x at 0.4 m/s against a force on the cone's edge.
    The free velocity is -0.5 m/s along z everywhere, so V = 0.5 m/s (the largest |rate|
    0.2, |r| 0.4, |r_free| 0.5) and F = |(0.3, 0, 1)| N."""
    contacts = ContactSet(
        nodes=[0, 1, 2],
        normal=np.tile([0.0, 0.0, 1.0], (3, 1)),
        gap=[0.0, gap1, 0.0],
        obstacle_velocity=np.zeros((3, 3)),
        friction=[0.5, 0.5, 0.5],
        obstacle=[0, 0, 0],
    )
    forces = np.array([[0.3, 0.0, 1.0], [0.0, 0.0, 0.0], [-0.25, 0.0, 0.5]])
    w = np.zeros((4, 3))
    w[1] = [0.1, 0.0, -0.1]
    w[2] = [0.4, 0.0, 0.0]
    w_free = np.tile([0.0, 0.0, -0.5], (4, 1))
    return contacts, forces, w, w_free


def check(contacts, forces, w, w_free, **options) -> Violations:
    return violations(contacts, forces, w.ravel(), w_free.ravel(), DT, **options)


def test_contacts_that_meet_the_conditions_violate_none():
    found = check(*three_contacts())
    assert found.velocity_scale == pytest.approx(0.5, rel=1e-15)
    assert found.force_scale == pytest.approx(np.hypot(0.3, 1.0), rel=1e-15)
    assert found.checked == 3
    assert found.largest == pytest.approx(0.0, abs=1e-15)


def test_each_violation_is_its_closed_form():
    F = np.hypot(0.3, 1.0)
    contacts, forces, w, w_free = three_contacts()
    w[1, 2] = -0.3  # gap rate 0.2 - 0.3 = -0.1 m/s with no force: 0.1 / V
    found = check(contacts, forces, w, w_free)
    assert found.penetration == pytest.approx(0.2, rel=1e-12)
    assert found.complementarity == pytest.approx(0.0, abs=1e-15)  # p_n = 0 there

    contacts, forces, w, w_free = three_contacts()
    w[0, 2] = 0.05  # a loaded contact opening at 0.05 m/s: min(1 / F, 0.05 / V)
    assert check(contacts, forces, w, w_free).complementarity == pytest.approx(0.1, rel=1e-12)

    contacts, forces, w, w_free = three_contacts()
    forces[1, 2] = -0.2  # pulling: -p_n / F, and outside its cone by mu 0.2
    found = check(contacts, forces, w, w_free)
    assert found.tension == pytest.approx(0.2 / F, rel=1e-12)
    assert found.cone == pytest.approx(0.1 / F, rel=1e-12)

    contacts, forces, w, w_free = three_contacts()
    forces[0, 0] = 0.6  # |p_t| = 0.6 > mu p_n = 0.5, sticking: 0.1 over the edge, both ways
    F6 = np.hypot(0.6, 1.0)
    found = check(contacts, forces, w, w_free)
    assert found.cone == pytest.approx(0.1 / F6, rel=1e-12)
    assert found.slip == pytest.approx(0.1 / F6, rel=1e-12)

    contacts, forces, w, w_free = three_contacts()
    w[2, 0] = -0.4  # sliding along its friction force: p_t is 2 mu p_n from its place
    assert check(contacts, forces, w, w_free).slip == pytest.approx(2 * 0.25 / F, rel=1e-12)

    contacts, forces, w, w_free = three_contacts()
    w[0, 1] = 1e-3  # a slow slip under a force inside the cone: |y_t| / V
    assert check(contacts, forces, w, w_free).slip == pytest.approx(1e-3 / 0.5, rel=1e-12)


def test_held_nodes_are_left_out_and_the_push_out_cap_is_the_solvers():
    contacts, forces, w, w_free = three_contacts()
    w[1, 2] = -0.3  # penetrating, but node 1 is held along z
    found = check(contacts, forces, w, w_free, held=np.array([5]))
    assert found.checked == 2 and found.penetration == 0.0
    assert check(contacts, forces, w, w_free, held=np.array([3, 4])).checked == 3  # not along n

    # 1 mm deep (rate -1 m/s), leaving at 0.1 m/s: at a 0.1 m/s push-out cap that removes it
    contacts, forces, w, w_free = three_contacts(gap1=-1e-3)
    w[1] = [0.0, 0.0, 0.1]
    assert check(contacts, forces, w, w_free, max_push_out_speed=0.1).penetration == 0.0
    # without it the gap rate is -1 + 0.1 on the scale V = 1 m/s
    assert check(contacts, forces, w, w_free).penetration == pytest.approx(0.9, rel=1e-12)


def test_bad_shapes_are_refused_naming_them():
    contacts, forces, w, w_free = three_contacts()
    with pytest.raises(ContactError, match="forces must have shape"):
        check(contacts, forces[:2], w, w_free)
    with pytest.raises(ContactError, match="w_free has shape"):
        violations(contacts, forces, w.ravel(), w_free.ravel()[:6], DT)


# The checker on stepped bodies -----------------------------------------------------------------


def stepped(sim: Simulation, contact: ObstacleContact, n_steps: int) -> list[Violations]:
    """Step and check every contact step on the velocities it ended with (its free velocity
    taken from its first contact solve, before any corotational shift)."""
    found, free = [], []

    def callback(context: StepContext) -> np.ndarray:
        if not free:
            free.append(context.w_free.copy())
        return contact(context)

    for _ in range(n_steps):
        held = sim.problem.constraints.active(sim.state.t, tol=1e-9 * sim.dt).dofs
        free.clear()
        contact.last = None
        sim.step(contact=callback)
        if contact.last is not None and contact.last.contacts.size:
            last = contact.last
            found.append(
                violations(last.contacts, last.forces, sim.state.w, free[0], sim.dt, None, held)
            )
    return found


def largest(found: list[Violations]) -> float:
    return max(v.largest for v in found)


def wedge() -> tuple[Simulation, ObstacleContact]:
    """A 2D block pushed into the corner of a floor (mu 0.3) and a wall (mu 0.2): its
    bottom-left node touches both."""
    body = Body(
        mesh=rectangle(0.1, 0.05, 6, 4, diagonal="crossed"),
        material=Elastic(1e4, 0.3),
        density=1000.0,
        thickness=0.02,
    )
    sim = Simulation(body, dt=DT, gravity=(0.0, -G))
    sim.add_load("push", body.mesh.nodes_where(lambda p: p[:, 0] > 0.099), np.array([[-0.2, 0.0]]))
    floor = StaticObstacle(kind="plane", friction=0.3, name="floor")
    wall = StaticObstacle(kind="plane", rotation=ROT_Y_90, friction=0.2, name="wall")
    return sim, ObstacleContact(body, [floor, wall], margin=1e-3)


def spinning_cube(kinematics: str, n: int = 5) -> tuple[Simulation, ObstacleContact]:
    """A 4 cm cube of n^3 nodes 0.5 mm above a floor (mu 0.5), falling at 0.3 m/s and spinning at
    (3, 0, 10) rad/s: it lands on an edge, its nodes slide, stick and leave."""
    s = 0.04
    mesh = box((s,) * 3, (n,) * 3, origin=(-s / 2, -s / 2, 5e-4))
    material = KelvinVoigt(1e5, 5.0, 0.3)
    body = Body(mesh=mesh, material=material, density=1000.0, kinematics=kinematics)
    sim = Simulation(body, dt=DT, gravity=(0.0, 0.0, -G))
    arms = mesh.points - mesh.points.mean(axis=0)
    sim.set_initial(v=np.cross([3.0, 0.0, 10.0], arms) + [0.0, 0.0, -0.3])
    return sim, ObstacleContact(body, [StaticObstacle(kind="plane", friction=0.5)], margin=2e-3)


def test_linear_contacts_meet_the_conditions_to_the_solves_tolerance():
    sim, contact = wedge()  # two contacts on one node
    assert largest(stepped(sim, contact, 20)) < 1e-8
    sim, contact = spinning_cube("linear")
    found = stepped(sim, contact, 40)
    assert len(found) > 30
    assert largest(found) < 1e-8


def pressed_and_turned(n: int = 4) -> tuple[Simulation, ObstacleContact]:
    """A corotational 4 cm cube on a floor (mu 0.5), pressed by 2 N on its top and turned
    about z by a 0.02 N m couple on it, about what its friction can hold: its bottom
    nodes slip, some slowly."""
    s = 0.04
    mesh = box((s,) * 3, (n,) * 3, origin=(-s / 2, -s / 2, 0.0))
    material = KelvinVoigt(1e5, 5.0, 0.3)
    body = Body(mesh=mesh, material=material, density=1000.0, kinematics="corotational")
    sim = Simulation(body, dt=DT, gravity=(0.0, 0.0, -G))
    top = mesh.nodes_where(lambda p: p[:, 2] > s - 1e-9)
    sim.add_load("press", top, np.array([[0.0, 0.0, -2.0 / top.size]]))
    arms = mesh.points[top] - mesh.points[top].mean(axis=0)
    arms[:, 2] = 0.0
    sim.add_load("turn", top, 0.02 * np.cross([0.0, 0.0, 1.0], arms) / (arms**2).sum())
    return sim, ObstacleContact(body, [StaticObstacle(kind="plane", friction=0.5)], margin=1e-3)


def test_corotational_contacts_meet_the_conditions_to_the_match_tolerance():
    # the spinning cube's nodes near the floor that carry no force were once matched to no
    # velocity: one ended a step 2.5e-4 V into the floor (5 x 5 x 5 nodes, step 34)
    sim, contact = spinning_cube("corotational")
    found = stepped(sim, contact, 40)
    assert len(found) > 30
    assert largest(found) < 1e-6
    sim, contact = pressed_and_turned()
    assert largest(stepped(sim, contact, 40)) < 1e-6


@pytest.mark.slow
def test_a_corotational_grasp_turn_meets_the_conditions_to_the_match_tolerance():
    # grasp_turn_3d's phases at a tenth of their length on a 4 x 4 x 4-node cube: turned by
    # 90 degrees, put down on its side and let go, its unloaded nodes on the table were
    # once matched to no velocity (8.6e-4 V into the table while it rests)
    cosim = build(
        "three_element", DT, 4, "cube", model="gripper_wrist.xml", kinematics="corotational"
    )
    soft = cosim.soft("cube")
    turn = Phase(0.1 * TURN_TIME, targets={"act_turn": np.pi / 2}, interpolation="smooth")
    solve, free, found = soft.solver.solve, [], []

    def recording(context: StepContext, contacts: ContactSet, dim: int):
        if not free:
            free.append(context.w_free.copy())
        return solve(context, contacts, dim)

    def observe(c: CoSimulation) -> None:
        if free and soft.last_candidates.size:
            held = soft.sim.problem.constraints.active(c.time - DT, tol=1e-9 * DT).dofs
            found.append(
                violations(
                    soft.last_candidates,
                    soft.last_forces,
                    soft.state.w,
                    free[0],
                    DT,
                    soft.solver.max_push_out_speed,
                    held,
                )
            )
        free.clear()

    soft.solver.solve = recording
    ScenarioRunner(cosim, scenario(SQUEEZE, LIFT, 0.1, 0.1, carry=[turn])).run(observe=observe)
    assert len(found) > 200
    assert largest(found) < 1e-6
