"""`softmj bench contact`: how the soft step with its contact solve scales with the contact set.

FE core only (no MuJoCo), so the figures are the soft solve alone. A 4 cm food-like cube
(Maxwell, E = 5e4 Pa, tau = 1 s, nu = 0.45, density 1000, inertia on, gravity off, bottom face
fixed, dt = 1 ms) of n x n x n nodes, n in SIZES, meets a rigid `StaticObstacle` moving in
stages of constant velocity, in two scenarios:

- pad: a flat box wider than the top face approaches, presses 1 mm in, slides 1 mm with
  friction, holds while a prescribed constraint grips the nodes it touches (the grasp proxy:
  a constraint that starts and ends, changing the constraint set), and lifts off. Over the
  whole face it touches all n * n top nodes at once.
- sphere: a 1 cm ball indents the top centre 2 mm and lifts off; its patch grows node by node.

Each contact step is classed by its contact set against the last step's: first (the last had
none), held (the same nodes), changing (nodes entered or left); the steps where the grip starts
and ends are classed apart (with the factorizations they made) and those between in none. The
bare step is the same body stepped with no contact callback; `constraint` is a bare step at
which the same grip constraint starts, with no contact (its response rows are not cached).
Scenarios and bare steps are timed in interleaved rounds in this one process: per class the
median step of a round, the least over the rounds, so the ratios to bare are fair on a noisy
machine. The growth exponent is the least-squares slope of log step time against log
contacts across the pad's sizes (n * n contacts each).

On a shared machine run it with OPENBLAS_NUM_THREADS=1: threaded dense solves of a few
hundred contacts wait on busy cores (steps then take ten times longer, erratically); the
result records the setting.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from softmj.bench.timing import seconds_per_call
from softmj.core.body import Body
from softmj.core.contact import ContactSolver
from softmj.core.meshgen import box
from softmj.core.obstacles import ObstacleContact, StaticObstacle
from softmj.core.rheology import Maxwell
from softmj.core.simulation import Simulation

DT = 1e-3  # [s]
EDGE = 0.04  # [m], the cube's edge
E, DASHPOT, NU, DENSITY = 5e4, 5e4, 0.45, 1000.0  # [Pa], [Pa s] (tau = 1 s), [-], [kg/m^3]
SIZES, QUICK_SIZES = (6, 10, 15, 20), (6, 10)  # nodes along each edge
MARGIN = 2.5e-4  # [m], detection distance (above the 0.1 mm an obstacle moves per step)
FRICTION = 0.5
PAD_HALF = (0.03, 0.03, 0.005)  # [m], wider than the top face and than its slide
SPHERE_RADIUS = 0.01  # [m]
PRESS, SLIDE, LIFT = 0.05, 0.05, 0.1  # [m/s]: 0.05 or 0.1 mm per step (twice in quick mode)
#: Wall time [s] after which a scenario stops; what it measured by then is reported, capped.
SCENARIO_BUDGET = 90.0
#: The classes of contact steps (module docstring).
CLASSES = ("held", "changing", "first", "grip_start", "grip_end")


@dataclass(frozen=True)
class Stage:
    """The obstacle moving at a constant velocity [m/s] for some steps; with `grip`, the nodes
    it touches when the stage starts are held by a prescribed constraint until it ends."""

    steps: int
    velocity: tuple[float, float, float]
    grip: bool = False


def cube(n: int) -> Body:
    """The cube of n x n x n nodes, its bottom face at z = 0."""
    mesh = box((EDGE, EDGE, EDGE), (n, n, n))
    return Body(mesh=mesh, material=Maxwell(E, DASHPOT, NU), density=DENSITY, name=f"cube {n}^3")


def simulation(body: Body) -> Simulation:
    """A fresh simulation of `body` (its own integrator and caches), bottom face fixed."""
    sim = Simulation(body, dt=DT)
    sim.fix("bottom", np.flatnonzero(body.mesh.points[:, 2] <= 1e-12))
    return sim


def scenarios(quick: bool) -> dict[str, tuple[StaticObstacle, list[Stage]]]:
    """Each scenario's obstacle at t = 0 (each stage sets its velocity) and its stages.

    The obstacle starts 1.5 steps of approach beyond the margin, so the first, factorizing,
    steps see no contact; quick mode takes half the steps at twice the speed (same depths).
    """
    start_gap = MARGIN + 1.5 * PRESS * DT
    approach = math.ceil(start_gap / (PRESS * DT))
    centre = (EDGE / 2, EDGE / 2)
    k = 2 if quick else 1
    pad = StaticObstacle(
        kind="box",
        size=PAD_HALF,
        position=(*centre, EDGE + start_gap + PAD_HALF[2]),
        friction=FRICTION,
        name="pad",
    )
    pad_stages = [
        Stage(approach, (0.0, 0.0, -PRESS)),
        Stage(20 // k, (0.0, 0.0, -PRESS * k)),  # 1 mm in
        Stage(20 // k, (SLIDE * k, 0.0, 0.0)),  # 1 mm along x
        Stage(3, (0.0, 0.0, 0.0), grip=True),
        Stage(20 // k, (0.0, 0.0, LIFT * k)),  # 2 mm up: off by the end
    ]
    sphere = StaticObstacle(
        kind="sphere",
        size=(SPHERE_RADIUS,),
        position=(*centre, EDGE + start_gap + SPHERE_RADIUS),
        friction=FRICTION,
        name="sphere",
    )
    sphere_stages = [
        Stage(approach, (0.0, 0.0, -PRESS)),
        Stage(40 // k, (0.0, 0.0, -PRESS * k)),  # 2 mm in
        Stage(25 // k, (0.0, 0.0, LIFT * k)),  # 2.5 mm up
    ]
    return {"pad": (pad, pad_stages), "sphere": (sphere, sphere_stages)}


def moved(obstacle: StaticObstacle, at: float, velocity: Sequence[float]) -> StaticObstacle:
    """`obstacle` from time `at` [s] on moving at `velocity` [m/s] from where it is then."""
    position, _ = obstacle.pose(at)
    return StaticObstacle(
        kind=obstacle.kind,
        size=obstacle.size,
        position=position - np.asarray(velocity) * at,
        rotation=obstacle.rotation,
        friction=obstacle.friction,
        linear_velocity=velocity,
        name=obstacle.name,
    )


def play(body: Body, obstacle: StaticObstacle, stages: list[Stage]) -> dict:
    """One run of a scenario on a fresh simulation: the wall time [s] of each step by class
    (`CLASSES`; the steps while the grip holds are in none), the factorizations at the
    grip's start and end, the most contacts, the contact solves that did not converge and
    whether the budget cut the run short."""
    sim = simulation(body)
    solver = ContactSolver()
    times: dict[str, list[float]] = {name: [] for name in CLASSES}
    factorized: dict[str, int] = {}
    last_nodes, most, unconverged, capped = np.zeros(0, np.int64), 0, 0, False
    grip_left: int | None = None  # steps the grip holds after this one, while it holds
    began = time.perf_counter()
    for stage in stages:
        obstacle = moved(obstacle, sim.state.t, stage.velocity)
        contact = ObstacleContact(body, [obstacle], MARGIN, solver=solver)
        for step in range(stage.steps):
            event = None
            if stage.grip and step == 0:
                grip(sim, last_nodes, stage.steps)
                event, grip_left = "grip_start", stage.steps - 1
            elif grip_left is not None:
                event = "gripped" if grip_left else "grip_end"
                grip_left = grip_left - 1 if grip_left else None
            factorizations = sim.integrator.factorizations
            start = time.perf_counter()
            sim.step(contact)
            seconds = time.perf_counter() - start
            result = contact.last
            nodes = result.contacts.nodes
            if event in ("grip_start", "grip_end"):
                factorized[event] = sim.integrator.factorizations - factorizations
            elif event is None and nodes.size:
                if not last_nodes.size:
                    event = "first"
                elif np.array_equal(nodes, last_nodes):
                    event = "held"
                else:
                    event = "changing"
            if event in times:
                times[event].append(seconds)
            unconverged += not result.converged
            most, last_nodes = max(most, nodes.size), nodes
            capped = time.perf_counter() - began > SCENARIO_BUDGET
            if capped:
                break
        if capped:
            break
    return {
        "times": times,
        "factorizations": factorized,
        "contacts": most,
        "unconverged": unconverged,
        "capped": capped,
    }


def grip(sim: Simulation, nodes: np.ndarray, steps: int) -> None:
    """Hold `nodes` where they are for `steps` steps from now: the grasp proxy, a prescribed
    constraint that starts now and ends after those steps."""
    now = sim.state.t
    held = sim.state.u.reshape(-1, 3)[nodes]
    sim.prescribe("grip", nodes, ([now], [held]), start=now, end=now + (steps - 0.5) * DT)


def bare_seconds(body: Body) -> float:
    """Wall time [s] of one step of the body alone (no contact callback), after the
    factorizing first step."""
    sim = simulation(body)
    sim.step()
    start = time.perf_counter()
    sim.step()
    calls = max(5, min(200, int(0.2 / (time.perf_counter() - start))))
    return seconds_per_call(sim.step, calls)


def constraint_change(body: Body) -> tuple[float, int]:
    """Wall time [s] of the bare step at which a grip on the top face starts, and the
    factorizations it made."""
    sim = simulation(body)
    sim.step()
    top = np.flatnonzero(body.mesh.points[:, 2] >= EDGE - 1e-12)
    grip(sim, top, 2)
    factorizations = sim.integrator.factorizations
    start = time.perf_counter()
    sim.step()
    return time.perf_counter() - start, sim.integrator.factorizations - factorizations


def growth_exponent(contacts: Sequence[float], seconds: Sequence[float]) -> float:
    """Least-squares slope of log(seconds) against log(contacts); nan below two points."""
    if len(contacts) < 2:
        return math.nan
    return float(np.polyfit(np.log(contacts), np.log(seconds), 1)[0])


def best_round(runs: list[dict], bare_ms: float) -> dict[str, dict]:
    """Per class: the least over the rounds of a round's median step [ms] (None if the class
    never occurred), its ratio to the bare step and the most steps a round had in it; the
    grip's start and end also with the factorizations they made."""
    out = {}
    for name in CLASSES:
        medians = [1e3 * statistics.median(r["times"][name]) for r in runs if r["times"][name]]
        ms = min(medians) if medians else None
        out[name] = {
            "ms": ms,
            "x_bare": None if ms is None else ms / bare_ms,
            "steps": max(len(r["times"][name]) for r in runs),
        }
        if name in runs[0]["factorizations"]:
            out[name]["factorizations"] = runs[0]["factorizations"][name]
    return out


def run(quick: bool = False, sizes: Sequence[int] | None = None) -> dict:
    sizes = tuple(sizes or (QUICK_SIZES if quick else SIZES))
    rounds = 1 if quick else 2
    cases = scenarios(quick)
    warm = cube(min(sizes))
    for obstacle, stages in cases.values():  # loads (or compiles) the numba kernels
        play(warm, obstacle, stages)
    bodies = {n: cube(n) for n in sizes}
    bare = dict.fromkeys(sizes, math.inf)
    change = {n: (math.inf, 0) for n in sizes}
    runs: dict[tuple[int, str], list[dict]] = {(n, name): [] for n in sizes for name in cases}
    for _ in range(rounds):
        for n, body in bodies.items():
            bare[n] = min(bare[n], bare_seconds(body))
            change[n] = min(change[n], constraint_change(body))
            for name, (obstacle, stages) in cases.items():
                runs[n, name].append(play(body, obstacle, stages))
    rows = []
    for (n, name), played in runs.items():
        bare_ms = 1e3 * bare[n]
        classes = best_round(played, bare_ms)
        if name == "pad":  # the bare grip holds the pad's contact nodes, the top face
            ms, factorizations = 1e3 * change[n][0], change[n][1]
            classes["constraint"] = {
                "ms": ms,
                "x_bare": ms / bare_ms,
                "steps": 1,
                "factorizations": factorizations,
            }
        rows.append(
            {
                "size": n,
                "scenario": name,
                "n_dofs": bodies[n].n_dofs,
                "contacts": max(r["contacts"] for r in played),
                "bare_ms": bare_ms,
                "classes": classes,
                "unconverged": max(r["unconverged"] for r in played),
                "capped": any(r["capped"] for r in played),
            }
        )
    pad = [row for row in rows if row["scenario"] == "pad"]
    exponents = {}
    for name in (*CLASSES, "constraint"):
        measured = [r for r in pad if r["classes"][name]["ms"] is not None]
        points = [(r["contacts"], r["classes"][name]["ms"]) for r in measured]
        exponents[name] = growth_exponent(*zip(*points, strict=True)) if points else math.nan
    return {
        "dt": DT,
        "rounds": rounds,
        "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "unset"),
        "rows": rows,
        "growth_exponent": exponents,
    }


COLUMNS = (*CLASSES, "constraint")


def _cell(figures: dict | None) -> str:
    if figures is None or figures["ms"] is None:
        return "-"
    return f"{figures['ms']:.2f} ({figures['x_bare']:.1f})"


def report(result: dict) -> str:
    """A plain-text rendering of `run`'s result."""
    lines = [
        f"Contact step cost at dt = {result['dt'] * 1e3:g} ms, FE core only: ms per step "
        f"(x bare), best of {result['rounds']} interleaved rounds, OPENBLAS_NUM_THREADS "
        f"{result['openblas_threads']}",
        f"  {'cube':<6}{'scenario':<9}{'dofs':>7}{'contacts':>9}{'bare':>8}"
        + "".join(f"{name:>17}" for name in COLUMNS),
    ]
    for row in result["rows"]:
        cube_name = f"{row['size']}^3"
        notes = [f"{row['unconverged']} solves unconverged"] if row["unconverged"] else []
        notes += ["capped"] if row["capped"] else []
        lines.append(
            f"  {cube_name:<6}{row['scenario']:<9}{row['n_dofs']:>7}"
            f"{row['contacts']:>9}{row['bare_ms']:>8.2f}"
            + "".join(f"{_cell(row['classes'].get(name)):>17}" for name in COLUMNS)
            + (f"  ({', '.join(notes)})" if notes else "")
        )
    lines.append("  steps held/changing/first; factorizations at grip_start/grip_end/constraint:")
    for row in result["rows"]:
        classes = row["classes"]
        steps = "/".join(str(classes[name]["steps"]) for name in CLASSES[:3])
        made = "/".join(
            str(classes.get(name, {}).get("factorizations", "-")) for name in COLUMNS[3:]
        )
        lines.append(
            f"    {row['size']}^3 {row['scenario']}: {steps}"
            + (f"; {made}" if row["scenario"] == "pad" else "")
        )
    lines.append(
        "  growth exponent of the pad's step time in its contacts: "
        + ", ".join(f"{name} {value:.2f}" for name, value in result["growth_exponent"].items())
    )
    return "\n".join(lines)
