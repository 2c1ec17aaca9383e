"""The derivation: generated/ is current, and the Appendix A cross-check finds what it should."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import sympy as sp

from derive import appendix_a, crosscheck, kinematics, lagrange
from derive.symbols import (
    I0,
    I1,
    I2,
    POINT_MASSES,
    alpha_d,
    beta_L_d,
    g,
    gamma_L,
    l1,
    l2,
    m1,
    m2,
    r0,
    r2,
    x0,
    y0,
)

ROOT = Path(__file__).resolve().parents[1]


def test_generated_folder_is_what_derive_writes_today():
    """Derives into a temporary folder and compares byte for byte (python -m derive --check)."""
    result = subprocess.run([sys.executable, "-m", "derive", "--check"], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


@pytest.fixture(scope="module")
def verdicts():
    return {v.name: v for v in crosscheck.check()}


def test_every_entry_is_checked_and_recorded(verdicts):
    names = [f"A{i}{j}" for i in range(1, 8) for j in range(i, 8)] + [f"b{i}" for i in range(1, 8)]
    assert list(verdicts) == names
    records = json.loads((ROOT / "generated" / "appendix_a_check.json").read_text())
    assert [r["name"] for r in records] == names
    assert {r["name"]: r["agrees"] for r in records} == {n: v.agrees for n, v in verdicts.items()}


def test_A34_differs_from_print_by_missing_factor_2(verdicts):
    """The printed A34 has -l1 m2 r2 cos(gamma_L); the derivation gives twice that."""
    assert sp.simplify(verdicts["A34"].difference - l1 * m2 * r2 * sp.cos(gamma_L)) == 0
    assert not verdicts["A35"].agrees and verdicts["A36"].agrees


def test_b2_print_omits_the_thighs_weight(verdicts):
    """b2 prints -g(m0 + 2 m2); the weight term must be -g(m0 + 2 m1 + 2 m2)."""
    weight = verdicts["b2"].derived.subs({s: 0 for s in verdicts["b2"].derived.free_symbols if s.name.endswith("_d")})
    assert sp.expand(weight.coeff(g)) == sp.expand(-(sp.Symbol("m0", positive=True) + 2 * m1 + 2 * m2))
    assert 2 * g * m1 in sp.Add.make_args(verdicts["b2"].difference)


def test_b6_knee_velocity_term_is_a_square(verdicts):
    """The correct b6 carries -l1 m2 r2 (alpha' - beta_L')^2 sin(gamma_L), not the printed bracket."""
    d = verdicts["b6"].derived
    velocity_part = d.subs({g: 0, sp.Symbol("F_Lx", real=True): 0, sp.Symbol("F_Ly", real=True): 0})
    velocity_part = velocity_part.subs(sp.Symbol("M_L2", real=True), 0)
    expected = -l1 * m2 * r2 * (alpha_d - beta_L_d) ** 2 * sp.sin(gamma_L) + alpha_d**2 * m2 * r0 * r2 * sp.sin(
        sp.Symbol("beta_L", real=True) - gamma_L
    )
    assert sp.expand(velocity_part - expected) == 0
    assert not verdicts["b6"].agrees


def test_agreeing_entries(verdicts):
    """Everything not listed in the README's table of errors agrees exactly."""
    wrong = {n for n, v in verdicts.items() if not v.agrees}
    assert wrong == {"A34", "A35", "b1", "b2", "b3", "b6", "b7"}


def test_transcription_is_not_the_derivation():
    """Guard against a transcription that silently copies the derivation."""
    assert appendix_a.A["A34"] != lagrange.mass_matrix()[2, 3].subs(POINT_MASSES)


def test_standing_tips_are_straight_below_the_hip():
    zero = {s: 0 for s in kinematics.tips.free_symbols if s.name in ("alpha", "beta_L", "beta_R", "gamma_L", "gamma_R")}
    tips = kinematics.tips.subs(zero)
    assert list(tips) == [x0, y0 - r0 - l1 - l2, x0, y0 - r0 - l1 - l2]


def test_link_inertias_enter_only_the_rotational_block():
    A = lagrange.mass_matrix()
    assert sp.expand(A[2, 2] - A[2, 2].subs({I0: 0, I1: 0, I2: 0})) == I0 + 2 * I1 + 2 * I2
    assert sp.expand(A[3, 5] - A[3, 5].subs({I2: 0})) == -I2
    assert A[0, 2].has(I0) is False and A[1, 3].has(I1) is False


def test_rhs_has_no_l2_outside_the_tip_forces():
    """l2 is a shank length: it can only enter b through the tip lever arms of F."""
    b = lagrange.rhs()
    forces = {sp.Symbol(n, real=True): 0 for n in ("F_Lx", "F_Ly", "F_Rx", "F_Ry")}
    assert not any(entry.subs(forces).has(l2) for entry in b)
