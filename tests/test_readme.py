"""The README's Python quickstart runs as written and shows what it says it shows."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_quickstart_runs_and_its_dent_and_balance_are_as_stated(capsys):
    text = README.read_text()
    code = re.search(r"## Python quickstart\n\n```python\n(.*?)```", text, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "README quickstart", "exec"), namespace)
    dent = namespace["u"][-1, [187, 189, 191, 193]].mean()
    assert abs(dent - -0.0418) < 5e-5  # "about -0.0418 m", as the comment says
    assert namespace["sim"].account.balance_error() < 1e-6  # "balance ~ 0"
    capsys.readouterr()
