"""`softmj bench effects`: what each effect of a scene costs per step, and that an effect a
scene switches off costs nothing.

Every case is a scene (plain data through `softmj.scene.parse_scene`) run by the same loop as
`softmj run` (`softmj.runner.execute`), after one warm-up step that factorizes. Cases:

* core: a 2D 20 x 20 square, bottom fixed, top pushed, dt = 1 ms. The bare step is inertia
  and one spring; each other case adds one effect (gravity, a dashpot, Maxwell or
  three-element branch, the energy account, a measure, one logging channel recorded to an
  .rrd every step) or swaps inertia for quasi-static balance. "switched off" is the bare
  scene with every effect present in the file but off: gravity, energy and a dashpot branch
  switched off and logging channels listed with no recording.
* coupled: the bundled push scene (softmj demo) without contact, then with frictionless
  contact, with friction, and with the geoms and contacts channels.

Cases are timed in interleaved rounds (per case: the mean step of a round, the best round),
so the ratios against the bare step in the same process are fair on a busy machine.
"""

from __future__ import annotations

import copy
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softmj.recording import RerunRecorder
from softmj.resources import bundled_scene
from softmj.runner import execute
from softmj.scene import assemble, build, parse_scene

DT = 1e-3  # [s]
SPRING = {"kind": "spring", "E": 1e6}
BRANCHES = {
    "dashpot": {"kind": "dashpot", "c": 40.0},
    "maxwell": {"kind": "maxwell", "E": 1e6, "c": 2e6},
    "three_element": {"kind": "three_element", "E": 1e6, "c1": 40.0, "c2": 2e6},
}


def core_scene(nodes: int, duration: float) -> dict:
    """The bare core case as scene data: inertia and one spring, nothing else."""
    return {
        "name": "bench_core",
        "solver": {"dt": DT, "duration": duration},
        "bodies": [
            {
                "name": "square",
                "density": 1000.0,
                "thickness": 0.01,
                "mesh": {
                    "generator": "rectangle",
                    "width": 0.3,
                    "height": 0.3,
                    "nx": nodes,
                    "ny": nodes,
                },
                "material": {"name": "bench", "nu": 0.48, "branches": [dict(SPRING)]},
                "constraints": [
                    {"name": "bottom", "nodes": {"box": {"lower": [0, 0], "upper": [0.3, 0]}}},
                    {
                        "name": "push",
                        "nodes": {"box": {"lower": [0.1, 0.3], "upper": [0.2, 0.3]}},
                        "components": ["y"],
                        "path": {"times": [0.0, 10.0], "values": [0.0, -0.5]},
                    },
                ],
            }
        ],
        "logging": {"every": 1, "channels": []},
    }


@dataclass(frozen=True)
class Case:
    """A benchmark case: scene data, whether it records, and the case its extra cost is
    counted against (None: the group's bare step)."""

    data: dict
    recorded: bool = False
    over: str | None = None


BARE = "bare step (inertia + spring)"
OFF = "switched off (in the file, off)"
COUPLED_BARE = "coupled bare (MuJoCo, no contact)"


def core_cases(nodes: int, duration: float) -> dict[str, Case]:
    bare = core_scene(nodes, duration)

    def variant(*edits) -> dict:
        data = copy.deepcopy(bare)
        for edit in edits:
            edit(data)
        return data

    def effects(**switches):
        return lambda d: d.setdefault("effects", {}).update(switches)

    cases = {BARE: Case(bare), "+ gravity": Case(variant(effects(gravity=True)))}
    for kind, branch in BRANCHES.items():
        cases[f"+ {kind} branch"] = Case(variant(_add_branch(branch)))
    cases["quasi-static instead of inertia"] = Case(variant(effects(inertia=False)))
    cases["+ energy account"] = Case(variant(effects(energy=True)))
    cases["+ measure"] = Case(variant(_add_measure))
    for channel in ("mesh", "deformation", "constraints"):
        cases[f"+ log {channel}"] = Case(variant(_channels([channel])), recorded=True)
    cases["+ log energy (over the account)"] = Case(
        variant(effects(energy=True), _channels(["energy"])),
        recorded=True,
        over="+ energy account",
    )
    cases[OFF] = Case(
        variant(
            effects(gravity=False, energy=False, dashpot=False),
            _add_branch(BRANCHES["dashpot"]),
            _channels(["mesh", "deformation", "constraints"]),
        )
    )
    return cases


def _add_branch(branch: dict):
    def edit(data: dict) -> None:
        data["bodies"][0]["material"]["branches"].append(dict(branch))

    return edit


def _add_measure(data: dict) -> None:
    data["measures"] = [
        {
            "name": "dent",
            "body": "square",
            "nodes": {"box": {"lower": [0.1, 0.3], "upper": [0.2, 0.3]}},
            "component": "y",
        }
    ]


def _channels(channels: list[str]):
    def edit(data: dict) -> None:
        data["logging"]["channels"] = channels

    return edit


def coupled_cases(duration: float) -> dict[str, Case]:
    """The bundled push scene without contact, with contact, friction and its channels."""
    demo = tomllib.loads(bundled_scene("demo").read_text())
    demo["solver"]["duration"] = duration
    demo["logging"] = {"every": 1, "channels": []}
    demo.pop("measures", None)

    def variant(channels: list[str] | None = None, **effects: bool) -> dict:
        data = copy.deepcopy(demo)
        data["effects"] = {"gravity": True, **effects}
        if channels:
            data["logging"]["channels"] = channels
        return data

    friction = "+ friction"
    return {
        COUPLED_BARE: Case(variant(contact=False)),
        "+ contact (frictionless)": Case(variant(friction=False)),
        friction: Case(variant(), over="+ contact (frictionless)"),
        "+ log geoms": Case(variant(["geoms"]), recorded=True, over=friction),
        "+ log mesh": Case(variant(["mesh"]), recorded=True, over=friction),
        "+ log mesh + contacts": Case(
            variant(["mesh", "contacts"]), recorded=True, over="+ log mesh"
        ),
    }


def step_times(data: dict, recorded: bool, folder: Path, tag: str) -> np.ndarray:
    """Wall time [s] of every step (with its logging) of the scene run by
    `softmj.runner.execute`, after a warm-up step that factorizes."""
    spec = parse_scene(data, f"<bench {tag}>", folder)
    scene = build(spec, assemble(spec, record=recorded))
    scene.step()
    recorder = RerunRecorder(folder / f"{tag}.rrd", blueprint=False) if recorded else None
    stamps = [time.perf_counter()]
    execute(scene, recorder, observe=lambda _: stamps.append(time.perf_counter()))
    return np.diff(stamps)


def measure(cases: dict[str, Case], rounds: int, folder: Path, group: str) -> dict[str, float]:
    """Seconds per step of each case: the mean step of a round (contact steps vary a lot, so
    the mean is the cost), the least over interleaved rounds (robust to a round that ran
    beside a busy neighbour)."""
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(rounds):
        for index, (name, case) in enumerate(cases.items()):
            times = step_times(case.data, case.recorded, folder, f"{group}{index}")
            best[name] = min(best[name], float(times.mean()))
    return best


def run(quick: bool = False) -> dict:
    """Per-step cost [us] of every case, its ratio to the group's bare step and its extra
    cost over the case it adds to."""
    nodes, core_duration, coupled_duration = (12, 0.3, 0.05) if quick else (20, 1.0, 0.3)
    rounds = 2 if quick else 5
    result: dict = {"dt": DT, "core_nodes": nodes, "rounds": rounds, "groups": {}}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for group, cases in (
            ("core", core_cases(nodes, core_duration)),
            ("coupled", coupled_cases(coupled_duration)),
        ):
            per_step = measure(cases, rounds, folder, group)
            bare = next(iter(per_step.values()))
            result["groups"][group] = {
                name: {
                    "us_per_step": 1e6 * seconds,
                    "ratio": seconds / bare,
                    "over": cases[name].over or next(iter(cases)),
                    "extra_us": 1e6 * (seconds - per_step[cases[name].over or next(iter(cases))]),
                }
                for name, seconds in per_step.items()
            }
    result["switched_off_ratio"] = result["groups"]["core"][OFF]["ratio"]
    return result


def report(result: dict) -> str:
    lines = [
        f"Per-step cost of each effect (dt = {result['dt'] * 1e3:g} ms; mean step, best of "
        f"{result['rounds']} interleaved rounds)"
    ]
    for group, rows in result["groups"].items():
        title = (
            f"core: 2D square {result['core_nodes']}x{result['core_nodes']} nodes"
            if group == "core"
            else "coupled: the demo push scene (MuJoCo pusher_planar.xml)"
        )
        bare = next(iter(rows))
        lines += ["", title, f"  {'case':<34}{'us/step':>9}{'vs bare':>9}{'extra us':>10}  over"]
        for name, row in rows.items():
            over = "" if row["over"] == bare else row["over"]
            lines.append(
                f"  {name:<34}{row['us_per_step']:>9.1f}{row['ratio']:>9.3f}"
                f"{row['extra_us']:>+10.1f}  {over}"
            )
    lines.append("")
    lines.append(
        f"switched-off effects / bare step = {result['switched_off_ratio']:.3f}: the same "
        "pipeline is built, with no state and no per-step call for them"
    )
    return "\n".join(lines)
