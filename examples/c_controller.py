"""A controller of your own, written in C, run inside bipedsym's compiled loop (no Python per sample).

`examples/c_controller/sway.c` holds the controller: the `control_fn` signature of bipedsym's
`sample_loop.h`, the command layout of the generated `layout.h`. This script compiles it through
bipedsym's build cache (`bipedsym.cbuild.load_library`: built once per source and compiler, checked on
every load), gives a Python object a `compiled_controller()` method returning
`bipedsym.sim.compiled.CompiledController`, and simulates 10 s of a robot standing on flat ground
under it. The same law written as a plain Python callable runs beside it (simulate then calls back
into Python once per sample) and gives the same trajectory, bit for bit: both evaluate the same
libm `sin` on the same numbers.

    python examples/c_controller.py
"""

from __future__ import annotations

import ctypes
import math
import time
from pathlib import Path

import numpy as np

from bipedsym import JointCommand, Params, Terrain, simulate
from bipedsym.cbuild import WARNINGS, arch_flags, load_library
from bipedsym.sim.compiled import CompiledController, layout_header
from bipedsym.sim.vector_field import N_JOINTS

SOURCE = Path(__file__).resolve().parent / "c_controller" / "sway.c"


class SwayState(ctypes.Structure):
    """sway_t of sway.c, field for field."""

    _fields_ = [("base", ctypes.c_double * N_JOINTS), ("amplitude", ctypes.c_double * N_JOINTS),
                ("omega", ctypes.c_double * N_JOINTS), ("phase", ctypes.c_double * N_JOINTS),
                ("kp", ctypes.c_double), ("kd", ctypes.c_double)]


# sway_t is 4 arrays of N_JOINTS doubles and 2 doubles, no padding: a field added on one side only is caught here
assert ctypes.sizeof(SwayState) == (4 * N_JOINTS + 2) * ctypes.sizeof(ctypes.c_double)


def library() -> ctypes.CDLL:
    """sway.c compiled and loaded (cached: the key is the source and the generated header)."""
    header = layout_header()

    def write_sources(folder: Path) -> list[Path]:
        (folder / "layout.h").write_text(header)
        (folder / SOURCE.name).write_bytes(SOURCE.read_bytes())
        return [folder / SOURCE.name]

    return load_library("example_sway", [SOURCE.read_bytes(), header], write_sources,
                        ["-O2", *arch_flags(), "-ffp-contract=off", *WARNINGS], symbols=["sway"])


class Sway:
    """The same law in Python: a callable (t, q, qd) -> JointCommand, and its C form for the loop."""

    def __init__(self, base, amplitude, omega, phase, kp: float, kd: float) -> None:
        self.base, self.amplitude, self.omega, self.phase = (np.asarray(v, float) for v in (base, amplitude, omega,
                                                                                              phase))
        self.kp, self.kd = kp, kd

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> JointCommand:
        # math.sin per joint: libm's sin, as the C code calls it (NumPy's vectorised sin may round differently)
        target = [b + a * math.sin(w * t + ph) for b, a, w, ph in zip(self.base, self.amplitude, self.omega,
                                                                       self.phase, strict=True)]
        return JointCommand(target, kp=self.kp, kd=self.kd)

    def compiled_controller(self) -> CompiledController:
        lib = library()
        state = SwayState((ctypes.c_double * N_JOINTS)(*self.base), (ctypes.c_double * N_JOINTS)(*self.amplitude),
                          (ctypes.c_double * N_JOINTS)(*self.omega), (ctypes.c_double * N_JOINTS)(*self.phase),
                          self.kp, self.kd)
        address = ctypes.cast(lib.sway, ctypes.c_void_p).value
        assert address is not None
        return CompiledController(address, ctypes.addressof(state), finish=lambda: None, keep=(lib, state))


def python_only(controller: Sway):
    """The controller as a plain callable, without its compiled form: simulate calls it once per sample."""
    return lambda t, q, qd: controller(t, q, qd)


def main() -> None:
    p = Params()
    # standing with the legs spread (left ahead), 2 mm above flat ground, at rest
    q0 = np.array([0.0, 0.0, 0.0, 0.25, -0.25, 0.1, 0.1])
    q0[1] = p.r0 + p.l1 * math.cos(0.25) + p.l2 * math.cos(0.15) + 0.002
    qd0 = np.zeros(7)
    sway = Sway(base=q0[3:], amplitude=[0.08, 0.08, 0.1, 0.1], omega=[2.1, 1.7, 2.9, 2.3], phase=[0, 1, 2, 3],
                kp=1500.0, kd=3.0)
    runs = {}
    for name, controller in (("C", sway), ("Python", python_only(sway))):
        t0 = time.perf_counter()
        runs[name] = simulate(p, Terrain.flat(), controller, q0, qd0, 10.0)
        print(f"{name} controller: 10 s simulated in {time.perf_counter() - t0:.3f} s (the first run builds or "
              f"loads the library), outcome {runs[name].outcome}")
    same = all(np.array_equal(getattr(runs["C"], a), getattr(runs["Python"], a)) for a in ("q", "qd", "M", "F"))
    print(f"same trajectory, bit for bit: {same}")
    if not same:
        raise SystemExit("the C and Python controllers disagree")


if __name__ == "__main__":
    main()
