"""Every example runs: each examples/*.py `run(...)` with a short duration, and its `main`
where a short command line exists (STYLE.md: examples are run by the tests)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

#: Short keyword arguments of each example's run(...).
SHORT_RUN = {
    "hirai_push": dict(nodes=4, until=0.3),
    "rheology_bar": dict(preset="Maxwell", test="creep", times=[0.0, 0.1, 0.2], dt=0.01),
    "push_2d": dict(duration=0.1, nodes=(13, 7)),
    "grasp_lift_3d": dict(hold=0.02, scale=0.05, nodes=4),
}
#: A short command line of each example's main(argv), where it has one.
SHORT_MAIN = {
    "hirai_push": ["--nodes", "4", "--until", "0.2", "--json"],
    "rheology_bar": ["--preset", "KelvinVoigt", "--times", "0", "0.1", "--json"],
    "push_2d": ["--duration", "0.05", "--json"],
}


def load(name: str):
    path = EXAMPLES / f"{name}.py"
    if not path.is_file():
        pytest.fail(f"examples/{name}.py is listed here but missing")
    spec = importlib.util.spec_from_file_location(f"example_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_example_file_has_short_arguments_here():
    present = sorted(p.stem for p in EXAMPLES.glob("*.py"))
    missing = [name for name in present if name not in SHORT_RUN]
    assert not missing, f"add short run(...) arguments for {missing} to SHORT_RUN"


@pytest.mark.parametrize("name", sorted(SHORT_RUN))
def test_example_run_returns_a_result(name):
    module = load(name)
    result = module.run(**SHORT_RUN[name])
    assert isinstance(result, dict) and result
    json.dumps(result)  # plain data, as --json prints it


@pytest.mark.parametrize("name", sorted(SHORT_MAIN))
def test_example_main_prints_json_last(name, capsys):
    module = load(name)
    assert module.main(SHORT_MAIN[name]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert isinstance(json.loads(last), dict)
