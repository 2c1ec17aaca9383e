"""The example programs: every examples/*.py runs on its own, from an empty folder, and exits 0."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
#: Seconds each example may take before it counts as hung: a bound, not a speed target (all of them together are
#: meant to stay under 20 s; the crouch takes 1.7 s on 2 loaded cores), >= 10x a loaded run.
TIMEOUT_S = 120
#: What an example's output must say, beyond running: the crouch solves and ends 8 cm lower.
EXPECT = {"casadi_opti_crouch.py": ("Solve_Succeeded", "torso 1.264 -> 1.184 m"),
          "c_controller.py": ("same trajectory, bit for bit: True", "outcome ok")}


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.py")))
def test_example_runs(name, tmp_path):
    r = subprocess.run([sys.executable, str(EXAMPLES / name)], cwd=tmp_path, capture_output=True, text=True,
                       timeout=TIMEOUT_S)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.strip(), f"{name} printed nothing"
    for text in EXPECT.get(name, ()):
        assert text in r.stdout, r.stdout
    assert list(tmp_path.iterdir()) == [], f"{name} wrote files"


def test_every_expectation_names_an_example():
    assert set(EXPECT) <= {p.name for p in EXAMPLES.glob("*.py")}
