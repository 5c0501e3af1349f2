"""`softmj bench cosim`: what a coupling step costs, against the bare soft step and MuJoCo flex.

Three parts, each timed in this one process in interleaved rounds (the best round kept), so
the ratios are fair on a noisy machine:

1. The demos (softmj.demos.push_2d and softmj.demos.grasp_lift_3d, the examples' scenarios,
   run through their own `run`): the per-step split of `CoSimulation.timings` (MuJoCo step,
   contact detection, soft solve with the contacts, exchange), the coupling step over the
   bare soft step of the same body (the same Body stepped alone, gravity on, no contact),
   also with the same scenario played alone (no measurements between the steps and the
   first, factorizing, step left out, as the bare step is timed; the factorizations at
   grasps and releases count), and the grasp-lift's real-time factor (simulated time /
   wall time of the whole run); without --quick also the push on two finer meshes, to show
   how the ratio goes with size, and the grasp-lift of the realistic sizes the targets name:
   a 10 x 10 x 10-node cube and a 366-node cylinder.
2. MuJoCo's own flex beside softmj: the same elastic tet mesh (a block with its base
   pinned) pushed by models/pusher.xml's finger along the same servo targets at the same
   dt, MuJoCo as a raw ``<flex dim="3">`` (built by `softmj.bench.flex.flex_xml`, contacts
   with the finger on, integrator="discrete", which flex elasticity needs) and softmj as a
   `CoSimulation` of an `Elastic` body with the same E, nu and density: wall time per step,
   ratio, whether each stays stable, and the peak servo force of the push.
3. The BADQACC case: MuJoCo flex under integrator="Euler" at dt = 1 ms on the 6 x 6 x 6 grid
   with young = 1e4 (`softmj.bench.flex.flex_badqacc_case`: resets with Rayleigh damping
   0.01 s, stable undamped) and softmj on the same mesh, E, dt and damping (KelvinVoigt with
   c = damping E, the stiffness-proportional equivalent), and undamped: softmj stays finite
   and settles on the static sag.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable

import mujoco
import numpy as np
import scipy.sparse.linalg as spla

from softmj.bench.flex import captured_mujoco_warnings, flex_badqacc_case, flex_xml
from softmj.bench.timing import seconds_per_call
from softmj.core.body import Body
from softmj.core.meshgen import box
from softmj.core.rheology import Elastic, KelvinVoigt
from softmj.core.simulation import Simulation
from softmj.coupling import CoSimulation, Phase, ScenarioRunner, SoftBodySpec, Timings
from softmj.demos import grasp_lift_3d as grasp
from softmj.demos import push_2d as push
from softmj.errors import DivergenceError
from softmj.resources import model_path

DT = 1e-3  # [s]
#: The pushed block of part 2: 5 x 5 x 3 cm, 7 x 7 x 4 nodes, base pinned [m], [-].
BLOCK, BLOCK_NODES = (0.05, 0.05, 0.03), (7, 7, 4)
BLOCK_E, BLOCK_NU, BLOCK_DENSITY = 1e5, 0.3, 1000.0  # [Pa], [-], [kg/m^3]
FINGER_RADIUS = 0.008  # [m], pusher.xml's finger_tip
FLEX_RADIUS = 1e-3  # [m], the flex's collision radius (its surface sits this far out)
PUSH_DEPTH = 4e-3  # [m], finger target below the block's top
#: The BADQACC case (softmj.bench.flex.flex_badqacc_case): E [Pa], nu, rho, Rayleigh damping [s].
BAD_E, BAD_NU, BAD_DENSITY, BAD_DAMPING = 1e4, 0.3, 1000.0, 0.01
#: push_2d on finer meshes (nodes along x, z) and the simulated time of those runs [s].
FINER_PUSH_NODES, FINER_PUSH_DURATION = ((49, 25), (97, 49)), 0.8
#: The grasp-lift at realistic sizes: name, nodes, shape (softmj.demos.grasp_lift_3d.run).
LARGER_GRASPS = (("grasp_lift_3d 10^3", 10, "cube"), ("grasp_lift_3d cyl", 5, "cylinder"))


# Part 1: the demos -----------------------------------------------------------------------------


def bare_step_seconds(cosim: CoSimulation, body: str, steps: int = 300) -> float:
    """Wall time [s] of one step of the co-simulated body alone (same Body, dt and gravity,
    no MuJoCo, no contact), after the factorizing first step."""
    soft = cosim.soft(body)
    sim = Simulation(
        soft.spec.body,
        dt=cosim.dt,
        gravity=soft.placement.gravity(cosim.mujoco.model.opt.gravity),
        inertia=soft.spec.inertia,
        alpha=soft.spec.alpha,
    )
    sim.step()
    return seconds_per_call(sim.step, steps)


def scenario_alone_ms(cosim: CoSimulation, phases: list[Phase]) -> float:
    """ms per coupling step of a scenario played with nothing else between the steps (the
    examples measure their results every step, which cools the caches of the next), after
    its first step, which factors the body's matrix, as the bare step is timed after its
    factorizing one (later factorizations, at grasps and releases, are counted)."""
    runner = ScenarioRunner(cosim, phases)
    steps = int(round(runner.scenario.duration / cosim.dt))
    runner.apply()
    cosim.step()
    cosim.timings = Timings()
    for _ in range(steps - 1):
        runner.apply()
        cosim.step()
    return cosim.timings.per_step_ms()["total"]


#: Per example: its run (returning the example's result), the same scenario alone
#: (`scenario_alone_ms`) and the bare step of its body [s].
Case = tuple[Callable[[], dict], Callable[[], float], Callable[[], float]]


def example_cases(quick: bool) -> dict[str, Case]:
    """The demos' cases (`Case`), and without --quick the push on finer meshes."""
    push_duration = 0.5 if quick else 1.5
    grasp_hold, grasp_scale = (0.3, 0.4) if quick else (2.0, 1.0)
    cases = {
        "push_2d": (
            lambda: push.run(duration=push_duration),
            lambda: scenario_alone_ms(
                push.build("three_element", DT), push.scenario(push.DEPTH, push_duration)
            ),
            lambda: bare_step_seconds(push.build("three_element", DT), "block"),
        ),
        "grasp_lift_3d": (
            lambda: grasp.run(hold=grasp_hold, scale=grasp_scale),
            lambda: scenario_alone_ms(
                grasp.build("three_element", DT),
                grasp.scenario(grasp.SQUEEZE, grasp.LIFT, grasp_hold, grasp_scale),
            ),
            lambda: bare_step_seconds(grasp.build("three_element", DT), "cube"),
        ),
    }
    # The push on finer meshes: how the ratio goes with the body's size (the contact set
    # along the table grows with the mesh, and its dense solve with it).
    for nodes in () if quick else FINER_PUSH_NODES:
        cases[f"push_2d {nodes[0]}x{nodes[1]}"] = finer_push(nodes)
    for name, nodes, shape in () if quick else LARGER_GRASPS:
        cases[name] = larger_grasp(nodes, shape)
    return cases


def finer_push(nodes: tuple[int, int]) -> Case:
    """The push demo's `Case` on a mesh of nodes[0] x nodes[1] nodes."""
    return (
        lambda: push.run(duration=FINER_PUSH_DURATION, nodes=nodes),
        lambda: scenario_alone_ms(
            push.build("three_element", DT, nodes),
            push.scenario(push.DEPTH, FINER_PUSH_DURATION),
        ),
        lambda: bare_step_seconds(push.build("three_element", DT, nodes), "block", steps=100),
    )


def larger_grasp(nodes: int, shape: str) -> Case:
    """The grasp-lift demo's `Case` on a larger body (`grasp_lift_3d.soft_mesh`)."""
    return (
        lambda: grasp.run(nodes=nodes, shape=shape),
        lambda: scenario_alone_ms(
            grasp.build("three_element", DT, nodes, shape),
            grasp.scenario(grasp.SQUEEZE, grasp.LIFT, 2.0),
        ),
        lambda: bare_step_seconds(grasp.build("three_element", DT, nodes, shape), shape, 100),
    )


def example_table(quick: bool, rounds: int) -> dict:
    """The per-step split, the ratios to the bare step and the real-time factor per example
    (the round with the least coupling step; the least bare step over the rounds). A short
    warm-up run first loads (or, on a fresh install, compiles) the numba kernels."""
    cases = example_cases(quick)
    push.run(duration=0.05)
    grasp.run(hold=0.05, scale=0.2)
    best: dict[str, dict] = {}
    bare, alone = dict.fromkeys(cases, math.inf), dict.fromkeys(cases, math.inf)
    for _ in range(rounds):
        for name, (run, scenario_alone, bare_step) in cases.items():
            result = run()
            if (
                name not in best
                or result["ms_per_step"]["total"] < best[name]["ms_per_step"]["total"]
            ):
                best[name] = result
            alone[name] = min(alone[name], scenario_alone())
            bare[name] = min(bare[name], bare_step())
    table = {}
    for name, result in best.items():
        split = result["ms_per_step"]
        bare_ms = 1e3 * bare[name]
        wall_ms = 1e3 * result["wall_s"] / result["steps"]
        table[name] = {
            "steps": result["steps"],
            "ms_per_step": split,
            "bare_ms_per_step": bare_ms,
            "coupling_ratio": split["total"] / bare_ms,
            "alone_ms_per_step": alone[name],
            "alone_ratio": alone[name] / bare_ms,
            "wall_ms_per_step": wall_ms,
            "real_time_factor": DT * result["steps"] / result["wall_s"],
            "max_action_reaction_rel": result["max_action_reaction_rel"],
        }
    for name, row in table.items():
        if name.startswith("grasp_lift_3d"):
            row["faster_than_real_time"] = row["real_time_factor"] > 1.0
    return table


# Part 2: MuJoCo flex and softmj pushed by the same finger ---------------------------------------


def block_mesh():
    """The block of part 2 centred on the finger axis, base on the table (z = 0)."""
    return box(BLOCK, BLOCK_NODES, origin=(-BLOCK[0] / 2, -BLOCK[1] / 2, 0.0))


def finger_target(t: float) -> float:
    """act_z target [m] at time t [s]: from the home pose above the block, press PUSH_DEPTH
    into the top centre (smoothly, 0.3 s), hold 0.2 s, withdraw."""
    top = BLOCK[2] + FINGER_RADIUS  # finger axis height when the tip touches the top
    home, above, pressed = 0.05, top + 0.004, top - PUSH_DEPTH

    def ramp(a: float, b: float, start: float, length: float) -> float:
        s = min(max((t - start) / length, 0.0), 1.0)
        return a + (b - a) * s * s * (3.0 - 2.0 * s)

    if t < 0.1:
        return ramp(home, above, 0.0, 0.1)
    if t < 0.6:
        return ramp(above, pressed, 0.1, 0.3)
    return ramp(pressed, above + 0.01, 0.6, 0.2)


def flex_push_model() -> mujoco.MjModel:
    """pusher.xml with the block as a raw 3D flex (base pinned) that the finger touches."""
    mesh = block_mesh()
    points, cells = np.asarray(mesh.points), np.asarray(mesh.cells)
    base = np.flatnonzero(points[:, 2] <= 1e-12)
    flex = flex_xml(points, cells, BLOCK_E, BLOCK_NU, BLOCK_DENSITY, DT, base, "discrete")
    nodes = re.findall(r'<body name="node\d+".*?</body>', flex)
    deformable = re.search(r"<deformable>.*</deformable>", flex, re.S).group(0)
    # collide with the finger (contype 2 / conaffinity 1), like the table does
    deformable = deformable.replace(
        'contype="0" conaffinity="0"', 'contype="1" conaffinity="2"'
    ).replace('radius="0"', f'radius="{FLEX_RADIUS:g}"')
    xml = model_path("pusher.xml").read_text()
    xml = xml.replace('integrator="implicitfast"', 'integrator="discrete"')
    xml = xml.replace("</worldbody>", "\n".join(nodes) + "\n</worldbody>\n" + deformable, 1)
    with captured_mujoco_warnings():
        return mujoco.MjModel.from_xml_string(xml)


def run_flex_push(steps: int) -> dict:
    """MuJoCo flex pushed by the finger: seconds per step, stability, peak servo force [N]."""
    model = flex_push_model()
    data = mujoco.MjData(model)
    z, act = model.joint("finger_z").qposadr[0], model.actuator("act_z").id
    data.qpos[z] = data.ctrl[act] = finger_target(0.0)
    mujoco.mj_forward(model, data)
    resets, peak = 0, 0.0
    with captured_mujoco_warnings() as messages:
        start = time.perf_counter()
        for _ in range(steps):
            data.ctrl[act] = finger_target(data.time)
            before = data.time
            mujoco.mj_step(model, data)
            resets += data.time < before + 0.5 * DT
            peak = max(peak, abs(float(data.actuator_force[act])))
        elapsed = time.perf_counter() - start
    finite = bool(np.all(np.isfinite(data.qpos)))
    warned = {mujoco.mjtWarning(i).name: int(n) for i, n in enumerate(data.warning.number) if n}
    return {
        "ms_per_step": 1e3 * elapsed / steps,
        "stable": finite and not resets and not warned,
        "resets": int(resets),
        "warnings": warned,
        "messages": messages[:3],
        "peak_force_N": peak,
        "nv": int(model.nv),
    }


def run_softmj_push(steps: int) -> dict:
    """softmj's co-simulation of the same block and finger motion."""
    mesh = block_mesh()
    body = Body(mesh=mesh, material=Elastic(BLOCK_E, BLOCK_NU), density=BLOCK_DENSITY, name="block")
    spec = SoftBodySpec(name="block", body=body, geoms=["finger_tip"])  # the base is pinned
    cosim = CoSimulation(model_path("pusher.xml"), [spec], dt=DT, record=False)
    cosim.soft("block").fix("base", np.flatnonzero(mesh.points[:, 2] <= 1e-12))
    act = cosim.mujoco.id("actuator", "act_z")
    peak, error = 0.0, None
    start = time.perf_counter()
    try:
        for _ in range(steps):
            cosim.set_ctrl("act_z", finger_target(cosim.time))
            cosim.step()
            peak = max(peak, abs(float(cosim.mujoco.data.actuator_force[act])))
    except DivergenceError as caught:
        error = str(caught)
    elapsed = time.perf_counter() - start
    u = cosim.soft("block").state.u
    return {
        "ms_per_step": 1e3 * elapsed / max(cosim.step_index, 1),
        "stable": error is None and bool(np.all(np.isfinite(u))),
        "error": error,
        "peak_force_N": peak,
        "split_ms": cosim.timings.per_step_ms(),
        "n_dofs": body.n_dofs,
    }


def flex_push_comparison(quick: bool, rounds: int) -> dict:
    """Both pushes, alternately, best round of each."""
    steps = 300 if quick else 800
    flex_best = softmj_best = None
    for _ in range(rounds):
        flex = run_flex_push(steps)
        if flex_best is None or flex["ms_per_step"] < flex_best["ms_per_step"]:
            flex_best = flex
        soft = run_softmj_push(steps)
        if softmj_best is None or soft["ms_per_step"] < softmj_best["ms_per_step"]:
            softmj_best = soft
    mesh = block_mesh()
    return {
        "steps": steps,
        "mesh": {"nodes": mesh.n_nodes, "tets": mesh.n_cells},
        "E": BLOCK_E,
        "nu": BLOCK_NU,
        "density": BLOCK_DENSITY,
        "flex": flex_best,
        "softmj": softmj_best,
        "wall_ratio_softmj_over_flex": softmj_best["ms_per_step"] / flex_best["ms_per_step"],
    }


# Part 3: the BADQACC case ---------------------------------------------------------------------


def softmj_badqacc(material_name: str, steps: int) -> dict:
    """softmj on flex_badqacc_case's mesh, E, dt: finite, and settled on the static sag."""
    mesh = box((0.1, 0.1, 0.1), (6, 6, 6))
    material = (
        KelvinVoigt(BAD_E, BAD_DAMPING * BAD_E, BAD_NU)
        if material_name == "kelvin_voigt"
        else Elastic(BAD_E, BAD_NU)
    )
    body = Body(mesh=mesh, material=material, density=BAD_DENSITY, name="grid")
    sim = Simulation(body, dt=DT, gravity=(0.0, 0.0, -9.81))
    base = np.flatnonzero(mesh.points[:, 2] <= 1e-12)
    sim.fix("base", base)
    error, done = None, 0
    start = time.perf_counter()
    try:
        for done in range(1, steps + 1):  # noqa: B007 - the count is reported
            sim.step()
    except DivergenceError as caught:
        error = str(caught)
    elapsed = time.perf_counter() - start
    u = sim.state.u
    held = (base[:, None] * 3 + np.arange(3)).ravel()
    free = np.setdiff1d(np.arange(body.n_dofs), held)
    K = body.matrix(body.spring_data).tocsc()
    static = np.zeros(body.n_dofs)
    static[free] = spla.spsolve(K[free][:, free], sim.problem.gravity_force()[free])
    finite = bool(np.all(np.isfinite(u)))
    return {
        "material": material_name,
        "c_Pa_s": BAD_DAMPING * BAD_E if material_name == "kelvin_voigt" else 0.0,
        "steps_done": done,
        "stable": error is None and finite,
        "error": error,
        "ms_per_step": 1e3 * elapsed / max(done, 1),
        "max_displacement_m": float(np.abs(u).max()) if finite else math.inf,
        "static_sag_m": float(np.abs(static).max()),
        "error_vs_static_rel": float(np.abs(u - static).max() / np.abs(static).max())
        if finite
        else math.inf,
    }


def badqacc_comparison(quick: bool) -> dict:
    steps = 500 if quick else 2000
    flex = flex_badqacc_case(steps)
    keep = ("stable", "resets", "warnings", "first_warning_step", "max_displacement")
    return {
        "steps": steps,
        "dt": DT,
        "E": BAD_E,
        "damping_s": BAD_DAMPING,
        "mujoco": {
            name: {
                k: ({w: n for w, n in v.items() if n} if k == "warnings" else v)
                for k, v in case.items()
                if k in keep
            }
            for name, case in flex.items()
        },
        "softmj": {name: softmj_badqacc(name, steps) for name in ("kelvin_voigt", "elastic")},
    }


# Entry points ----------------------------------------------------------------------------------


def run(quick: bool = False) -> dict:
    rounds = 1 if quick else 2
    examples = example_table(quick, rounds)
    return {
        "dt": DT,
        "rounds": rounds,
        "examples": examples,
        "coupling_ratio": {name: row["coupling_ratio"] for name, row in examples.items()},
        "alone_ratio": {name: row["alone_ratio"] for name, row in examples.items()},
        "grasp_lift_real_time_factor": examples["grasp_lift_3d"]["real_time_factor"],
        "grasp_lift_faster_than_real_time": examples["grasp_lift_3d"]["faster_than_real_time"],
        "flex_push": flex_push_comparison(quick, rounds),
        "badqacc": badqacc_comparison(quick),
    }


def report(result: dict) -> str:
    lines = [
        f"Coupling step cost at dt = {result['dt'] * 1e3:g} ms (best of {result['rounds']} "
        "interleaved rounds; ms per step)",
        f"  {'example':<18}{'mujoco':>8}{'detect':>8}{'solve':>8}{'exchange':>9}{'total':>8}"
        f"{'bare':>8}{'total/bare':>11}{'alone':>8}{'alone/bare':>11}{'wall':>8}"
        f"{'x real time':>12}",
    ]
    for name, row in result["examples"].items():
        s = row["ms_per_step"]
        lines.append(
            f"  {name:<18}{s['mujoco']:>8.3f}{s['detect']:>8.3f}{s['solve']:>8.3f}"
            f"{s['exchange']:>9.3f}{s['total']:>8.3f}{row['bare_ms_per_step']:>8.3f}"
            f"{row['coupling_ratio']:>11.1f}{row['alone_ms_per_step']:>8.3f}"
            f"{row['alone_ratio']:>11.1f}{row['wall_ms_per_step']:>8.3f}"
            f"{row['real_time_factor']:>12.2f}"
        )
    lines += [
        "  (solve = the soft step with its contact solve; total = in the example, which",
        "   measures its results between steps; alone = the same scenario with nothing",
        "   between the steps, as the bare step is timed; wall = the whole example per step,",
        "   scenario and measurements included)",
        *(
            f"  {name} faster than real time: {row['faster_than_real_time']}"
            for name, row in result["examples"].items()
            if "faster_than_real_time" in row
        ),
        "",
    ]
    push = result["flex_push"]
    flex, soft = push["flex"], push["softmj"]
    lines += [
        f"Same elastic block ({push['mesh']['nodes']} nodes, {push['mesh']['tets']} tets, "
        f"E = {push['E']:g} Pa, nu = {push['nu']:g}, base pinned) pushed by pusher.xml's "
        f"finger, {push['steps']} steps:",
        f"  MuJoCo flex (discrete): {flex['ms_per_step']:.3f} ms/step, stable {flex['stable']}"
        f" (resets {flex['resets']}, warnings {flex['warnings'] or 'none'}), peak push "
        f"{flex['peak_force_N']:.2f} N",
        f"  softmj CoSimulation:    {soft['ms_per_step']:.3f} ms/step, stable {soft['stable']}"
        f", peak push {soft['peak_force_N']:.2f} N",
        f"  softmj / flex wall time = {push['wall_ratio_softmj_over_flex']:.2f}",
        "",
    ]
    bad = result["badqacc"]
    lines.append(
        f"BADQACC case: 6x6x6 grid, E = {bad['E']:g} Pa, dt = {bad['dt'] * 1e3:g} ms, "
        f"{bad['steps']} steps"
    )
    for name, case in bad["mujoco"].items():
        lines.append(
            f"  MuJoCo {name:<16} stable {case['stable']!s:<5} resets {case['resets']:<4} "
            f"warnings {case['warnings'] or 'none'}"
        )
    for name, case in bad["softmj"].items():
        lines.append(
            f"  softmj {name:<16} stable {case['stable']!s:<5} c = {case['c_Pa_s']:g} Pa s, "
            f"max |u| {case['max_displacement_m'] * 1e3:.3f} mm, static sag "
            f"{case['static_sag_m'] * 1e3:.3f} mm (off by {case['error_vs_static_rel']:.1e})"
        )
    return "\n".join(lines)
