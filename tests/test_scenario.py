"""Scenario scripting: interpolation values, plain-data validation, runner against a model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softmj.coupling.scenario import (
    Event,
    Grasp,
    Phase,
    Release,
    Scenario,
    weight,
    weight_rate,
)
from softmj.errors import CouplingError

MODELS = Path(__file__).resolve().parents[1] / "models"


# Interpolation -------------------------------------------------------------------------------


@pytest.mark.parametrize("s", [0.0, 0.1, 0.25, 0.5, 0.8, 1.0])
def test_interpolation_closed_forms(s: float) -> None:
    assert weight("linear", s) == pytest.approx(s, abs=1e-15)
    assert weight("smooth", s) == pytest.approx(3 * s**2 - 2 * s**3, abs=1e-15)
    assert weight("minjerk", s) == pytest.approx(10 * s**3 - 15 * s**4 + 6 * s**5, abs=1e-15)
    assert weight("step", s) == 1.0


def test_interpolation_endpoints_symmetry_and_clipping() -> None:
    for kind in ("linear", "smooth", "minjerk"):
        assert weight(kind, 0.0) == 0.0 and weight(kind, 1.0) == 1.0
        assert weight(kind, 0.5) == pytest.approx(0.5, abs=1e-15)
        assert weight(kind, -1.0) == 0.0 and weight(kind, 2.0) == 1.0
    # smooth and minimum-jerk start and end at rest; the rates are the derivatives
    for kind in ("smooth", "minjerk"):
        assert weight_rate(kind, 1e-12) == pytest.approx(0.0, abs=1e-9)
        assert weight_rate(kind, 1 - 1e-12) == pytest.approx(0.0, abs=1e-9)
    h = 1e-6
    for kind in ("linear", "smooth", "minjerk"):
        for s in (0.2, 0.5, 0.7):
            fd = (weight(kind, s + h) - weight(kind, s - h)) / (2 * h)
            assert weight_rate(kind, s) == pytest.approx(fd, rel=1e-7)
    assert weight_rate("smooth", 0.5) == pytest.approx(1.5)
    assert weight_rate("minjerk", 0.5) == pytest.approx(1.875)


def test_unknown_interpolation_lists_valid() -> None:
    with pytest.raises(CouplingError, match=r"unknown interpolation 'cubic'.*'linear', 'smooth'"):
        Phase(1.0, interpolation="cubic")


# Python API ----------------------------------------------------------------------------------


def test_phase_and_scenario_python_api() -> None:
    scenario = Scenario(
        (
            Phase(0.5, targets={"act_z": 0.02}, interpolation="smooth"),
            Phase(1.5, events=[Grasp("pad_left", "pad_right", at=0.25)]),
            Phase(0.25, events=[Release("pad_left")]),
        )
    )
    assert scenario.duration == pytest.approx(2.25)
    np.testing.assert_allclose(scenario.starts, [0.0, 0.5, 2.0])
    assert scenario.phases[1].events[0].geoms == ("pad_left", "pad_right")
    assert scenario.target_names() == ["act_z"]


def test_phase_validation_messages() -> None:
    with pytest.raises(CouplingError, match="duration must be > 0 s, got -1"):
        Phase(-1)
    with pytest.raises(CouplingError, match="target 'act_z' must be finite"):
        Phase(1.0, targets={"act_z": float("nan")})
    with pytest.raises(CouplingError, match="grasp event at 2.0 s is past the phase end"):
        Phase(1.0, events=[Grasp("pad", at=2.0)])
    with pytest.raises(CouplingError, match="only grasp events take a force threshold"):
        Event(kind="release", geoms=("pad",), threshold=3.0)
    with pytest.raises(CouplingError, match="event kind must be one of"):
        Event(kind="squeeze", geoms=("pad",))


# Plain data ----------------------------------------------------------------------------------

DATA = [
    {"duration": 0.5, "targets": {"act_z": 0.015}, "interp": "smooth"},
    {"duration": 0.5, "targets": {"act_open": 0.026}},
    {"duration": 2.0, "grasp": ["pad_left", "pad_right"], "targets": {"act_z": 0.065}},
    {"duration": 0.5, "release": ["pad_left", "pad_right"], "name": "let go"},
]


def test_plain_data_round_trip() -> None:
    scenario = Scenario.from_data(DATA)
    assert [p.interpolation for p in scenario.phases] == ["smooth", "linear", "linear", "linear"]
    assert scenario.phases[2].events[0].kind == "grasp"
    assert scenario.phases[3].events[0].geoms == ("pad_left", "pad_right")
    again = Scenario.from_data(scenario.to_data())
    assert again == scenario or again.to_data() == scenario.to_data()


def test_plain_data_threshold_grasp() -> None:
    scenario = Scenario.from_data([{"duration": 1.0, "grasp": "pad_left", "grasp_threshold": 2.5}])
    event = scenario.phases[0].events[0]
    assert event.threshold == 2.5 and event.geoms == ("pad_left",)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"duration": 1.0}, "a scenario must be a list of phases, got dict"),
        ([{"duration": 1.0}, 3], "scenario phase 1 must be a table/dict, got int"),
        ([{"targets": {}}], "scenario phase 0: missing key 'duration'"),
        ([{"duration": "1s"}], "scenario phase 0 key 'duration' must be a number"),
        ([{"duration": 1.0}, {"duration": 0.0}], "scenario phase 1: phase duration must be > 0"),
        ([{"duration": 1.0, "interp": "cubic"}], "scenario phase 0 key 'interp': unknown"),
        ([{"duration": 1.0, "target": {}}], r"scenario phase 0: unknown keys \['target'\]"),
        ([{"duration": 1.0, "targets": [1, 2]}], "scenario phase 0 key 'targets' must be a table"),
        (
            [{"duration": 1.0, "targets": {"act_z": "up"}}],
            "scenario phase 0: phase target 'act_z' must be a number or 3 numbers",
        ),
        ([{"duration": 1.0, "grasp": [1]}], "scenario phase 0 key 'grasp' must be a list of geom"),
        ([{"duration": 1.0, "grasp_threshold": 3}], "'grasp_threshold' needs a 'grasp' list"),
        (
            [{"duration": 1.0, "grasp": ["pad"], "grasp_threshold": -1}],
            "scenario phase 0 key 'grasp': grasp threshold must be > 0 N",
        ),
        ([{"duration": 1.0, "name": 5}], "scenario phase 0 key 'name' must be a string"),
    ],
)
def test_plain_data_errors_name_phase_and_key(data: object, message: str) -> None:
    with pytest.raises(CouplingError, match=message):
        Scenario.from_data(data)


def test_unknown_target_lists_valid_actuators() -> None:
    from softmj import Body, Elastic, box
    from softmj.coupling import CoSimulation, ScenarioRunner, SoftBodySpec

    body = Body(mesh=box((0.01, 0.01, 0.01), (2, 2, 2)), material=Elastic(1e4, 0.3), density=1e3)
    cosim = CoSimulation(MODELS / "gripper.xml", [SoftBodySpec(name="cube", body=body)])
    with pytest.raises(CouplingError) as info:
        ScenarioRunner(cosim, [{"duration": 1.0, "targets": {"act_y": 0.1}}])
    text = str(info.value)
    assert "unknown target 'act_y'" in text
    assert "valid actuator names: ['act_x', 'act_z', 'act_open']" in text
    with pytest.raises(CouplingError, match=r"unknown geom 'pad_middle'.*'pad_left'"):
        ScenarioRunner(cosim, [{"duration": 1.0, "grasp": ["pad_middle"]}])
    with pytest.raises(CouplingError, match="an actuator target is one number"):
        ScenarioRunner(cosim, [{"duration": 1.0, "targets": {"act_z": [0, 0, 1]}}])


def test_runner_drives_ctrl_along_the_interpolation() -> None:
    from softmj import Body, Elastic, box
    from softmj.coupling import CoSimulation, ScenarioRunner, SoftBodySpec

    body = Body(
        mesh=box((0.01, 0.01, 0.01), (2, 2, 2), origin=(0.2, 0.0, 0.0)),
        material=Elastic(1e4, 0.3),
        density=1e3,
    )
    cosim = CoSimulation(
        MODELS / "pusher.xml", [SoftBodySpec(name="cube", body=body, gravity=False)], dt=1e-3
    )
    runner = ScenarioRunner(
        cosim,
        [
            Phase(0.1, targets={"act_z": 0.03}, interpolation="smooth"),
            Phase(0.1, targets={"act_x": -0.01}, interpolation="minjerk"),
        ],
    )
    ctrl = []
    runner.run(observe=lambda c: ctrl.append(c.mujoco.data.ctrl.copy()))
    ctrl = np.array(ctrl)
    # step k starts at t = k dt and commands the value at its end, (k + 1) dt
    t = 1e-3 * (np.arange(100) + 1)
    expected_z = 0.05 + (0.03 - 0.05) * (3 * (t / 0.1) ** 2 - 2 * (t / 0.1) ** 3)
    np.testing.assert_allclose(ctrl[:100, 1], expected_z, atol=1e-12)
    s = t / 0.1
    np.testing.assert_allclose(
        ctrl[100:, 0], -0.01 * (10 * s**3 - 15 * s**4 + 6 * s**5), atol=1e-12
    )
    np.testing.assert_allclose(ctrl[100:, 1], 0.03, atol=1e-15)
