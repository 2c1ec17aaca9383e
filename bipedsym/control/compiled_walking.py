"""The binding of the walking controller's C implementation (``bipedsym/csrc/walking.c``): its state
struct, generated into a header from the field lists here, and the compiled library.

The controller is written once, in C. `bipedsym.control.walking.WalkingController` holds a `walk_t`
(`state_type`) and calls ``walk_control`` once per sample when called from Python; simulate's
compiled loop calls the same function on the same struct between samples. The struct's C
declaration is generated from `gain_fields()` (`WalkGains`' fields), `BODY_FIELDS`, `INT_FIELDS` and
`STATE_FIELDS` (`walk_state_header`), and the ctypes type from the same lists, so Python and C
cannot disagree on a field's place.

The kinematics the controller reads and the leg's inverse kinematics are not written in walking.c:
they are the derivation's generated functions (`kinematics_function`, `leg_ik_function`), which
CasADi writes as C (``walk_model.c``, ``walk_model.h``) at every build of the library.
"""

from __future__ import annotations

import ctypes
import itertools
import tempfile
from functools import cache
from pathlib import Path

import casadi as ca

from bipedsym.cbuild import WARNINGS, arch_flags, build_mode, load_library, source_key, write_c_sources
from bipedsym.model import backends
from bipedsym.model.equations import N_PARAMS
from bipedsym.sim.compiled import layout_header
from bipedsym.sim.vector_field import N_Q

#: walk_t's fields after the gains and the body parameters (``double p[N_PARAMS]``, `Params.as_array`'s
#: order), in the C declaration's order: the inverse kinematics' reach limits (m, and a fraction of
#: the leg's length) and the sample period (s), then the finite-state machine's integers and its reals.
BODY_FIELDS = ("min_reach_margin", "max_reach", "sample_dt")
INT_FIELDS = ("stance", "steps", "n_prev", "has_step", "frozen_set", "has_vf", "has_last", "segment", "n_points")
STATE_FIELDS = ("t_switch", "step_x", "step_y", "frozen", "step_knee", "knee_goal", "vf", "last_phi", "last_gamma")


def gain_fields() -> tuple[str, ...]:
    """walk_gains_t's fields: `WalkGains`' names, in their order."""
    from bipedsym.control.walking import WalkGains

    return WalkGains.names()


#: walk_model_kinematics' output, part by part in order (name, size): walk_state.h's WALK_KIN_<NAME>
#: offsets and WALK_KIN_N, which walking.c reads it by.
KINEMATICS_OUT = (("TIPS", 4), ("HIP", 2), ("COM", 1), ("COMD", 1))


def kinematics_function() -> ca.Function:
    """``walk_model_kinematics(q (7), qd (7), p (13)) -> out (8)``: what the controller reads of the
    robot, composed of the derivation's generated functions (`KINEMATICS_OUT`'s parts): the leg tips
    [x_L, y_L, x_R, y_R] and the hip (x, y), m (``foot_positions``, ``joint_positions``), the whole
    robot's centre of mass x, m, and its rate, m/s (``center_of_mass``, ``center_of_mass_velocity``)."""
    q, qd, p = ca.SX.sym("q", N_Q), ca.SX.sym("qd", N_Q), ca.SX.sym("p", N_PARAMS)
    f = backends.casadi_function
    parts = {"TIPS": f("foot_positions")(q, p),
             "HIP": f("joint_positions")(q, p)[2:4],  # [torso top, hip, knee L, ...] as (x, y) pairs
             "COM": f("center_of_mass")(q, p)[0], "COMD": f("center_of_mass_velocity")(q, qd, p)[0]}
    out = ca.vertcat(*(parts[name] for name, _ in KINEMATICS_OUT))
    assert [parts[name].numel() for name, _ in KINEMATICS_OUT] == [n for _, n in KINEMATICS_OUT]
    # cse: the four functions share their sines and cosines (5 of each, not 11, once merged)
    return ca.Function("walk_model_kinematics", [q, qd, p], [out], ["q", "qd", "p"], ["out"], {"cse": True})


def leg_ik_function() -> ca.Function:
    """``walk_model_leg_ik(d (2), p (13), reach (2)) -> phi_gamma (2)``: the derivation's ``leg_ik``
    (`bipedsym.model.kinematics.leg_ik`), under the name walking.c calls."""
    ik = backends.casadi_function("leg_ik")
    d, p, reach = ca.SX.sym("d", 2), ca.SX.sym("p", N_PARAMS), ca.SX.sym("reach", 2)
    return ca.Function("walk_model_leg_ik", [d, p, reach], [ik(d, p, reach)], ["d", "p", "reach"], ["phi_gamma"],
                       {"cse": True})


@cache
def _model_code() -> dict[str, str]:
    """``walk_model.c`` and ``walk_model.h``, CasADi's C of `kinematics_function` and `leg_ik_function`."""
    cg = ca.CodeGenerator("walk_model.c", {"with_header": True, "casadi_real": "double"})
    for f in (kinematics_function(), leg_ik_function()):
        cg.add(f)
    with tempfile.TemporaryDirectory(prefix="bipedsym-walk-model-") as tmp:
        cg.generate(tmp + "/")
        return {name: (Path(tmp) / name).read_text() for name in ("walk_model.c", "walk_model.h")}


def _work_sizes() -> dict[str, int]:
    """The most arguments, results, integer and real work entries either generated function needs."""
    fs = (kinematics_function(), leg_ik_function())
    return {"ARG": max(f.sz_arg() for f in fs), "RES": max(f.sz_res() for f in fs),
            "IW": max(max(f.sz_iw() for f in fs), 1), "W": max(max(f.sz_w() for f in fs), 1)}


def walk_state_header() -> str:
    """The C header ``walk_state.h``: walk_gains_t and walk_t, from the field lists of this module, the
    work sizes of the generated functions (`_work_sizes`: WALK_MODEL_SZ_ARG, _RES, _IW, _W) and the
    layout of the kinematics' output (`KINEMATICS_OUT`: WALK_KIN_TIPS, _HIP, _COM, _COMD, _N)."""

    def decl(ctype: str, names: tuple[str, ...]) -> str:
        return f"  {ctype} {', '.join(names)};"

    return "\n".join([
        "/* Generated by bipedsym.control.compiled_walking.walk_state_header -- DO NOT EDIT. */",
        "#ifndef BIPEDSYM_WALK_STATE_H", "#define BIPEDSYM_WALK_STATE_H",
        *(f"#define WALK_MODEL_SZ_{k} {v}" for k, v in _work_sizes().items()),
        *(f"#define WALK_KIN_{name} {start}" for (name, _), start in
          zip(KINEMATICS_OUT, itertools.accumulate([0, *(n for _, n in KINEMATICS_OUT)]), strict=False)),
        f"#define WALK_KIN_N {sum(n for _, n in KINEMATICS_OUT)}",
        "typedef struct {", decl("double", gain_fields()), "} walk_gains_t;",
        "typedef struct {", "  walk_gains_t g;", f"  double p[{N_PARAMS}]; /* the body, Params.as_array() */",
        decl("double", BODY_FIELDS),
        "  const double* terrain; /* (n_points, 2) */", decl("long long", INT_FIELDS), decl("double", STATE_FIELDS),
        f"  double prev[{N_Q}], prev2[{N_Q}];", "} walk_t;", "#endif", ""])


def headers() -> dict[str, str]:
    """The generated headers walking.c includes, name -> text."""
    return {"layout.h": layout_header(), "walk_state.h": walk_state_header(),
            "walk_model.h": _model_code()["walk_model.h"]}


def generated_sources() -> dict[str, str]:
    """Every file a build of the controller generates, name -> text: `headers` and ``walk_model.c``."""
    return {**headers(), "walk_model.c": _model_code()["walk_model.c"]}


# -fno-builtin: sin, cos, atan2, acos, sqrt, frexp, ldexp are the C library's calls (never folded,
# fused into sincos or expanded inline); -ffp-contract=off: no fused multiply-adds.
_FLAGS = ("-O2", "-ffp-contract=off", "-fno-builtin", *WARNINGS)


@cache
def _library(mode: str) -> ctypes.CDLL:
    """The compiled controller of build `mode` (`bipedsym.cbuild.build_mode`), built on first use."""
    generated = generated_sources()

    def write_sources(tmp: Path) -> list[Path]:
        write_c_sources(tmp, generated)
        return [tmp / "walking.c", tmp / "walk_model.c"]

    lib = load_library("walking_control", source_key(generated), write_sources, (*_FLAGS, *arch_flags()),
                       hint="; the walking controller is compiled C (docs/native.md)",
                       symbols=("walk_control", "walk_swing_path", "walk_knee_goal", "walk_kinematics", "walk_leg_ik",
                                "walk_terrain_height", "walk_state_size"))
    ptr = ctypes.c_void_p
    lib.walk_control.argtypes = [ptr, ctypes.c_double, ptr, ptr, ptr]
    lib.walk_control.restype = ctypes.c_int
    lib.walk_swing_path.argtypes = [ptr, ctypes.c_double, ptr, ptr, ctypes.c_double, ctypes.c_double, ptr]
    lib.walk_swing_path.restype = None
    lib.walk_knee_goal.argtypes = [ptr, ctypes.c_double, ctypes.c_double]
    lib.walk_knee_goal.restype = ctypes.c_double
    lib.walk_kinematics.argtypes = [ptr, ptr, ptr, ptr]
    lib.walk_kinematics.restype = None
    lib.walk_leg_ik.argtypes = [ptr, ctypes.c_double, ctypes.c_double, ptr]
    lib.walk_leg_ik.restype = None
    lib.walk_terrain_height.argtypes = [ptr, ctypes.c_double]
    lib.walk_terrain_height.restype = ctypes.c_double
    return lib


def library() -> ctypes.CDLL:
    """The compiled controller (cached per build). Raises RuntimeError when no C compiler works."""
    return _library(build_mode())


@cache
def state_type() -> type[ctypes.Structure]:
    """The ctypes type of walk_t (its gains a nested walk_gains_t)."""
    gains = type("WalkGainsStruct", (ctypes.Structure,), {"_fields_": [(n, ctypes.c_double) for n in gain_fields()]})
    fields = [("g", gains), ("p", ctypes.c_double * N_PARAMS), *((n, ctypes.c_double) for n in BODY_FIELDS),
              ("terrain", ctypes.c_void_p),
              *((n, ctypes.c_longlong) for n in INT_FIELDS), *((n, ctypes.c_double) for n in STATE_FIELDS),
              ("prev", ctypes.c_double * N_Q), ("prev2", ctypes.c_double * N_Q)]
    return type("WalkState", (ctypes.Structure,), {"_fields_": fields})
