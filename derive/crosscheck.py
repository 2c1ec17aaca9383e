"""Cross-check of every Appendix A entry against the derivation, symbolically and numerically.

For each of the 28 upper-triangle entries of A and b1..b7:

* symbolic: `compact(printed - derived)` with the point-mass model (I0 = I1 = I2 = 0); the entry
  agrees when this is exactly 0 (`compact` turns every product of sines and cosines into sums,
  a canonical form for these trigonometric polynomials);
* numeric: both formulas at random states, moments, forces and parameters (seeded); the two
  verdicts must coincide, else the check itself is broken and derive stops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from . import appendix_a, lagrange
from .symbols import POINT_MASSES, F, M, params, q, qd

NUMERIC_SAMPLES = 200
NUMERIC_SEED = 20080101
NUMERIC_RTOL = 1e-10


@dataclass(frozen=True)
class Verdict:
    name: str
    agrees: bool
    difference: sp.Expr  # printed - derived
    derived: sp.Expr
    printed: sp.Expr
    numeric_rel_error: float
    signs_restored: bool

    def record(self) -> dict:
        """The machine-readable record of `generated/appendix_a_check.json`."""
        return {
            "name": self.name,
            "agrees": self.agrees,
            "difference": sp.sstr(self.difference),
            "derived": sp.sstr(self.derived),
            "printed": sp.sstr(self.printed),
            "numeric_max_rel_error": float(f"{self.numeric_rel_error:.2g}"),
            "extraction_restored_signs": self.signs_restored,
        }


def _derived_entries() -> dict[str, sp.Expr]:
    A = lagrange.mass_matrix().subs(POINT_MASSES)
    b = lagrange.rhs().subs(POINT_MASSES)
    out = {f"A{i + 1}{j + 1}": A[i, j] for i in range(7) for j in range(i, 7)}
    out.update({f"b{i + 1}": b[i] for i in range(7)})
    return out


def _random_arguments(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Random states, inputs and positive parameters, in the order of `_ARGS`."""
    state = [rng.uniform(-np.pi, np.pi, n) for _ in range(14)]
    inputs = [rng.normal(0.0, 50.0, n) for _ in range(8)]
    body = [rng.uniform(0.1, 2.0, n) for _ in params]
    return state + inputs + body


_ARGS = (*q, *qd, *M, *F, *params)


def _relative_error(printed: sp.Expr, derived: sp.Expr, values: list[np.ndarray]) -> float:
    f = sp.lambdify(_ARGS, [printed, derived], modules="numpy")
    p, d = (np.broadcast_to(np.asarray(v, dtype=float), values[0].shape) for v in f(*values))
    scale = max(np.max(np.abs(d)), np.max(np.abs(p)), 1.0)
    return float(np.max(np.abs(p - d)) / scale)


def check() -> list[Verdict]:
    """Verdicts for A11..A77 (upper triangle) and b1..b7, in that order."""
    derived = _derived_entries()
    printed = {**appendix_a.A, **appendix_a.b}
    assert list(derived) == list(printed), "transcription and derivation name different entries"
    values = _random_arguments(np.random.default_rng(NUMERIC_SEED), NUMERIC_SAMPLES)
    verdicts = []
    for name, d in derived.items():
        p = printed[name]
        difference = lagrange.compact(p - d)
        agrees = difference == 0
        rel = _relative_error(p, d, values)
        if agrees != (rel < NUMERIC_RTOL):
            raise RuntimeError(f"{name}: symbolic verdict {agrees} but numeric relative error {rel:.3g}")
        verdicts.append(Verdict(name, agrees, difference, d, p, rel, name in appendix_a.RESTORED_SIGNS))
    return verdicts


def markdown(verdicts: list[Verdict]) -> str:
    """A readable report: a summary table, then the correct formula of every wrong entry."""
    wrong = [v for v in verdicts if not v.agrees]
    lines = [
        "| entry | agrees | printed − derived |",
        "|---|---|---|",
    ]
    for v in verdicts:
        diff = "0" if v.agrees else f"`{sp.sstr(v.difference)}`"
        mark = "yes" if v.agrees else "**no**"
        if v.signs_restored:
            mark += " †"
        lines.append(f"| {v.name} | {mark} | {diff} |")
    lines += [
        "",
        f"{len(verdicts) - len(wrong)} of {len(verdicts)} entries agree. "
        "† signs lost in the text extraction were restored as '−' before comparing.",
        "",
        "Correct formulas (derived, point-mass model) of the entries that differ:",
        "",
    ]
    for v in wrong:
        lines.append(f"- **{v.name}** = `{sp.sstr(v.derived)}`")
    return "\n".join(lines) + "\n"
