"""The contact solve's contract (softmj.core.contact_contract): every contact force that reaches
MuJoCo met its tolerance, else the step stops with ContactSolveError.

Scenes: a 20 kg box set on a 3 cm soft cube on a table (a stiff damped cube carries it, a
soft one is crushed through), a cube crushed between two closing pads, a pad sliding over the
top face (a contact set that changes every step). Expected values: the box's weight m g and
the cube's uniaxial compression m g L / (E A) (linear elasticity, closed form).
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

import softmj.coupling.cosim as cosim_module
from softmj import Body, Elastic, KelvinVoigt, Simulation, box, cli
from softmj.core.contact import ContactResult, ContactSet, ContactSolver
from softmj.core.contact_contract import pinched_nodes, solve_within_tolerance
from softmj.core.obstacles import ObstacleContact, StaticObstacle
from softmj.coupling import CoSimulation, SoftBodySpec
from softmj.errors import ContactSolveError

G = 9.81
SIZE = 0.03  # cube edge [m]
SCENES = Path(__file__).resolve().parents[1] / "examples" / "scenes"
RTOL = 1e-6  # the examples' contact tolerance
MASS = 20.0  # the heavy box [kg]
NU = 0.45  # the cubes' Poisson ratio


def cube(material) -> Body:
    mesh = box((SIZE,) * 3, (4, 4, 4), origin=(-SIZE / 2, -SIZE / 2, 0.0))
    return Body(mesh=mesh, material=material, density=1100.0, name="cube")


def heavy_box_model() -> mujoco.MjModel:
    """A free 20 kg box 5 x 5 x 2 cm, its underside 0.5 mm above the cube's top face."""
    return mujoco.MjModel.from_xml_string(f"""
<mujoco model="heavy_box">
  <option timestep="0.001" gravity="0 0 -{G}"/>
  <worldbody>
    <geom name="table" type="plane" size="0.5 0.5 0.01"/>
    <body name="box" pos="0 0 {SIZE + 0.0105}">
      <freejoint/>
      <geom name="box" type="box" size="0.025 0.025 0.01" mass="{MASS}" contype="0"
            conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>""")


def pads_model(pads: list[tuple[str, tuple[float, float, float], tuple[float, ...]]]):
    """The table and mocap box pads (name, centre, half sizes) that MuJoCo collides with
    nothing."""
    bodies = "".join(
        f'<body name="{name}" mocap="true" pos="{" ".join(map(str, pos))}">'
        f'<geom name="{name}" type="box" size="{" ".join(map(str, half))}" contype="0" '
        'conaffinity="0"/></body>'
        for name, pos, half in pads
    )
    return mujoco.MjModel.from_xml_string(
        f'<mujoco><option timestep="0.001" gravity="0 0 -{G}"/><worldbody>'
        f'<geom name="table" type="plane" size="0.5 0.5 0.01"/>{bodies}</worldbody></mujoco>'
    )


def coupled(model: mujoco.MjModel, material, geoms: list[str]) -> CoSimulation:
    spec = SoftBodySpec(name="cube", body=cube(material), geoms=geoms)
    return CoSimulation(model, [spec], dt=1e-3, contact_options={"rtol": RTOL}, record=False)


@pytest.fixture
def returned(monkeypatch) -> list[ContactResult]:
    """Every contact result the co-simulation takes from the contract (and so sends to
    MuJoCo), in step order."""
    results: list[ContactResult] = []

    def recording(*args, **kwargs) -> ContactResult:
        result = solve_within_tolerance(*args, **kwargs)
        results.append(result)
        return result

    monkeypatch.setattr(cosim_module, "solve_within_tolerance", recording)
    return results


def assert_all_converged(results: list[ContactResult]) -> None:
    assert results, "no contact step was solved"
    worst = max(r.residual for r in results)
    assert all(r.converged for r in results) and worst <= RTOL, worst


def test_heavy_box_rests_on_a_stiff_cube_with_its_weight(returned) -> None:
    """E = 1 MPa, nearly critically damped (eta = 5e4 Pa s: c = eta A / L against
    2 sqrt(k m), k = E A / L): after 0.3 s the box rests on the cube, pressed by its weight
    (1%, what its remaining acceleration allows; measured 0.1%), its compression between the
    closed forms of a laterally confined cube, m g L / (M A) with the oedometric modulus
    M = E (1 - nu) / ((1 + nu) (1 - 2 nu)) (1.7 mm), and of a free-sliding one, m g L / (E A)
    (6.5 mm; friction on its end faces stiffens it; measured 4.5 mm)."""
    E = 1e6
    cosim = coupled(heavy_box_model(), KelvinVoigt(E, 5e4, NU), ["table", "box"])
    box_id = cosim.mujoco.id("body", "box")
    heights, forces = [], []
    for _ in range(300):
        cosim.step()
        heights.append(float(cosim.mujoco.data.xpos[box_id][2]))
        forces.append(cosim.contact_force("box"))
    assert_all_converged(returned)
    top = SIZE + 0.01  # the box centre on an uncompressed cube [m]
    free = MASS * G * SIZE / (E * SIZE**2)
    confined = free * (1 + NU) * (1 - 2 * NU) / (1 - NU)
    assert max(heights) <= SIZE + 0.0105 + 1e-9  # never thrown up
    compression = top - np.array(heights[-50:])
    assert np.all(compression > confined) and np.all(compression < free)
    np.testing.assert_allclose(forces[-50:], MASS * G, rtol=0.01)


def test_heavy_box_crushing_a_soft_cube_stops_with_the_named_error(returned) -> None:
    """E = 70 kPa cannot carry 20 kg on 9 cm^2 (m g / A = 218 kPa, a strain of 3): the box
    crushes the cube flat until its nodes are pinched between the box and the table, when no
    force can satisfy the step. The run stops there, naming the body, step and residual; the
    box was never thrown up (the unconverged forces, 18-108 kN before the contract, never
    reached MuJoCo)."""
    cosim = coupled(heavy_box_model(), Elastic(7e4, NU), ["table", "box"])
    box_id = cosim.mujoco.id("body", "box")
    heights = []
    with pytest.raises(ContactSolveError) as failure:
        for _ in range(200):
            cosim.step()
            heights.append(float(cosim.mujoco.data.xpos[box_id][2]))
    message = str(failure.value)
    assert "'cube'" in message and f"step {cosim.step_index + 1}" in message
    assert "pinched" in message and "nothing was sent to MuJoCo" in message
    assert len(heights) > 10 and max(heights) <= SIZE + 0.0105 + 1e-9
    assert_all_converged(returned)


def test_cube_crushed_between_closing_pads_stops_with_the_named_error(returned) -> None:
    """Two pads larger than the cube's faces close on it at 50 mm/s each until their faces
    meet (t = 0.31 s): the steps converge while the cube gives way (linear elements squeeze
    to any thickness under a finite force; measured: until the faces meet), and once its nodes
    are pinched between the pads the run stops with ContactSolveError."""
    half = (0.005, 0.025, 0.025)
    start = SIZE / 2 + half[0] + 5e-4
    model = pads_model(
        [("left", (-start, 0, SIZE / 2), half), ("right", (start, 0, SIZE / 2), half)]
    )
    cosim = coupled(model, Elastic(7e4, NU), ["table", "left", "right"])
    speed = 0.05
    with pytest.raises(ContactSolveError, match="pinched"):
        for _ in range(int((start - half[0]) / speed / cosim.dt)):
            x = start - speed * (cosim.time + cosim.dt)
            cosim.set_mocap("left", (-x, 0, SIZE / 2), velocity=(speed, 0, 0))
            cosim.set_mocap("right", (x, 0, SIZE / 2), velocity=(-speed, 0, 0))
            cosim.step()
    assert_all_converged(returned)


def test_pad_sliding_over_the_top_face_converges_every_step(returned) -> None:
    """A 1 cm wide pad pressed 1 mm into the top face slides 2.5 cm across it at 0.25 m/s:
    the nodes it presses change as its edges pass the node columns (1 cm apart: its leading
    edge passes x = 5 and 15 mm, its trailing edge x = -5 and 5 mm, so at least 4 changes)
    and every solve meets its tolerance."""
    half = (0.005, 0.02, 0.005)
    z0, speed = SIZE + half[2], 0.25
    model = pads_model([("pad", (-0.01, 0, z0), half)])
    cosim = coupled(model, Elastic(7e4, NU), ["table", "pad"])
    soft = cosim.soft("cube")
    slot = [g.name for g in soft.geoms].index("pad")
    pressed = []
    for _ in range(150):
        t = cosim.time + cosim.dt
        press, slide = min(t / 0.05, 1.0) * 1e-3, max(t - 0.05, 0.0) * speed
        velocity = (speed, 0, 0) if t > 0.05 else (0, 0, -0.02)
        cosim.set_mocap("pad", (-0.01 + slide, 0, z0 - press), velocity=velocity)
        cosim.step()
        c, forces = soft.last_candidates, soft.last_forces
        on = (c.obstacle == slot) & (np.abs(forces).sum(axis=1) > 0)
        pressed.append(frozenset(c.nodes[on].tolist()))
    assert_all_converged(returned)
    changes = sum(a != b for a, b in zip(pressed[50:], pressed[51:], strict=False))
    assert changes >= 4, changes


def stiff_block_step(rtol: float, max_iterations: int):
    """A stiff block (E = 100 MPa) on a frictional plane, as test_contact's: its step context,
    contacts, and a solver with these options."""
    mesh = box((0.08, 0.08, 0.04), (6, 6, 3))
    body = Body(mesh=mesh, material=KelvinVoigt(1e8, 1e5, 0.45), density=1000.0, name="stiff")
    sim = Simulation(body, dt=1e-3, gravity=(0.0, 0.0, -G))
    contact = ObstacleContact(body, [StaticObstacle(kind="plane", friction=0.5)], margin=1e-3)
    captured = {}

    def capture(context):
        captured["context"] = context
        return np.zeros(body.n_dofs)

    sim.integrator.step(sim.problem, sim.state, sim.dt, contact=capture)
    contacts = contact.detect(sim.state.u, 0.0)
    return captured["context"], contacts, ContactSolver(rtol=rtol, max_iterations=max_iterations)


def test_a_tolerance_below_round_off_raises_the_named_error() -> None:
    """rtol 1e-17 is below double round-off of the residual: neither the solve nor its cold
    retry can meet it, and the error names body, step, time, residual, rtol and contacts."""
    context, contacts, solver = stiff_block_step(1e-17, 5)
    with pytest.raises(ContactSolveError) as failure:
        solve_within_tolerance(solver, context, contacts, 3, "stiff")
    message = str(failure.value)
    assert "'stiff'" in message and "step 1 " in message and "t = 0.001 s" in message
    assert "rtol 1e-17" in message and f"{contacts.size} contacts" in message
    assert "cold retry of up to 20 sweeps" in message


def test_pinched_nodes_are_those_two_closing_surfaces_squeeze() -> None:
    """Node 0 between a floor (n = +z, gap 0.1 mm) and a ceiling (n = -z, gap 0.1 mm) coming
    down at 0.3 m/s: 0.2 mm of room, 0.3 mm of approach in dt = 1 ms, so pinched (closed
    form: g_i / dt + g_j / dt = 0.2 m/s < 0.3 m/s); node 1, whose ceiling comes at 0.1 m/s,
    is not; nor is node 2, whose two contacts are perpendicular."""
    up, down, side = (0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)
    contacts = ContactSet(
        nodes=[0, 0, 1, 1, 2, 2],
        normal=[up, down, up, down, up, side],
        gap=[1e-4] * 6,
        obstacle_velocity=[(0, 0, 0), (0, 0, -0.3), (0, 0, 0), (0, 0, -0.1), (0, 0, 0), (0, 0, 0)],
        friction=[0.5] * 6,
        obstacle=[0, 1, 0, 1, 0, 1],
    )
    np.testing.assert_array_equal(pinched_nodes(contacts, 1e-3), [0])


def test_a_run_whose_contact_solve_misses_ends_failed_with_the_reason(tmp_path) -> None:
    """push_2d.toml with rtol 1e-17 (below round-off, as above): `softmj run` exits 1 with a
    summary whose status is "failed" and whose reason is the ContactSolveError."""
    scene = tmp_path / "push.toml"
    text = (SCENES / "push_2d.toml").read_text()
    assert text.count("rtol = 1e-6") == 1
    scene.write_text(text.replace("rtol = 1e-6", "rtol = 1e-17"))
    out = tmp_path / "push.json"
    argv = ["run", str(scene), "--rrd", str(tmp_path / "push.rrd"), "--json", str(out), "--quiet"]
    assert cli.main(argv) == cli.EXIT_FAILED
    summary = json.loads(out.read_text())
    assert summary["status"] == "failed"
    assert summary["reason"].startswith("ContactSolveError: contact solve of body 'block'")
    assert "nothing was sent to MuJoCo" in summary["reason"]
