"""The robot for MuJoCo: an MJCF of the five-link biped built with `mujoco.MjSpec`, and how its joints
map onto q.

MuJoCo is three-dimensional; the robot moves in its x-z plane (bipedsym's y is MuJoCo's z, up)::

    torso  slide x0 (along x), slide y0 (along z), hinge alpha (about +y), at the torso's centre of mass
    hip_L, hip_R     hinges about +y, r0 below the torso's centre of mass
    knee_L, knee_R   hinges about +y, l1 below the hip
    tip_L, tip_R     sites at the paper's point tips, l2 below the knee; spheres centred there (5 mm,
                     1 cm on the matched ground) are the only geoms that touch the ground

A MuJoCo hinge about +y turns a hanging link backward, the way the paper's absolute angles turn,
so the torso's hinge is alpha, a hip's is -beta and a knee's is +gamma. In MuJoCo's joint order
(`JOINTS`)::

    qpos = [x0, y0, alpha, -beta_L, gamma_L, -beta_R, gamma_R]       (`to_qpos`; qvel alike)
    ctrl = [-beta_L, -beta_R, gamma_L, gamma_R] targets, rad         (`SERVOS`, position servos)
         + [M_L1, M_R1, M_L2, M_R2], N m, with motors=True           (`MOTORS`, the paper's moments)

The links are point masses at the paper's r0, r1, r2 (MuJoCo needs a positive inertia: 1e-6 kg m^2
where `Params` has I = 0; a link inertia I > 0 is the link's inertia about y, the axis it turns
about). The four servos are PD position actuators (kp `KP` N m/rad, kv `KD` N m s/rad, actuator
group `SERVO_GROUP`), the benchmark's joint controller. The motors (group `MOTOR_GROUP`, gear
`CTRL_SIGN`) apply the paper's moments M as they enter b(q, q', M, F): ctrl = M, N m, the sign
convention of `bipedsym.model.rhs`; `motors_only` switches the servos off for a torque-driven model,
and `drive` runs a bipedsym controller (a `JointCommand` per sample, evaluated every step, as
`simulate` does) through them. Capsules along the links and spheres at the masses are visual only
(group `VISUAL_GROUP`, no contact, no mass: the bodies' inertias are given, not taken from geoms).
Keyframes (`KEYFRAMES`): ``standing``, `bipedsym.model.standing_state` with the legs spread
`STAND_SPREAD` rad, and ``walk_start``, `bipedsym.control.walking.start_state` on the ground (with
MuJoCo's default contact raised `TIP_RADIUS`, so that the tip spheres rest on it rather than in it);
the servos' targets hold each posture.

Ground: a plane at height 0, or `terrain` as a height field (`hfield_heights`: the terrain's heights
on a grid of `HFIELD_DX` m from its first to its last point; MuJoCo interpolates linearly between
grid points, so the terrain's kinks are cut within one grid step; beyond its ends there is no
ground). Contact: MuJoCo's own, with its default constants (contact=None, the benchmark's robot),
or with contact=`ContactParams` constants that mimic bipedsym's spring-damper ground
(`contact_constants`): explicit contact pairs with solref = (-k_y w, -b_y w), w the tip's inverse
weight in MuJoCo's constraint space, at the smallest impedance MuJoCo takes, so that the normal
force is Eq. 5's -k_y y' - b_y y'' clipped at 0; the ground lies `MATCHED_TIP_RADIUS` below its
height, so that a tip sphere's distance to it is the paper's point tip's (docs/export.md compares
standing and walking with bipedsym's simulator).

MuJoCo's XML writer keeps 6 significant digits: `mjcf` warns where a parameter loses digits; the
`spec` and the model it compiles keep every digit.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from bipedsym._settings import Interval
from bipedsym._validate import choice
from bipedsym.model.params import Params
from bipedsym.sim.ground import ContactParams, Terrain
from bipedsym.sim.run import SAMPLE_DT, STEP_DT

if TYPE_CHECKING:
    import mujoco

#: Gains of the position actuators: N m/rad and N m s/rad (the benchmark's PD joint controller).
KP, KD = 2000.0, 3.0
#: MuJoCo's joints in qpos order, and where each takes its value from q: qpos[i] = SIGN[i] * q[FROM_Q[i]].
JOINTS = ("x0", "y0", "alpha", "hip_L", "knee_L", "hip_R", "knee_R")
QPOS_FROM_Q, QPOS_SIGN = (0, 1, 2, 3, 5, 4, 6), (1.0, 1.0, 1.0, -1.0, 1.0, -1.0, 1.0)
#: The actuated joints in ctrl order, and the coordinate each servo's target stands for:
#: ctrl[i] = SIGN[i] * q[FROM_Q[i]]. The moment M[i] acts on q[FROM_Q[i]], so a motor's gear is SIGN[i].
ACTUATORS = ("hip_L", "hip_R", "knee_L", "knee_R")
CTRL_FROM_Q, CTRL_SIGN = (3, 4, 5, 6), (-1.0, -1.0, 1.0, 1.0)
#: The actuators' names: the servos (ctrl[0:4]), then with motors=True the motors (ctrl[4:8] = M, N m).
SERVOS = tuple(f"{j}_servo" for j in ACTUATORS)
MOTORS = tuple(f"{j}_motor" for j in ACTUATORS)
#: Actuator groups (MuJoCo's `opt.disableactuator` switches a group off) and the visual geoms' group.
SERVO_GROUP, MOTOR_GROUP, VISUAL_GROUP, CONTACT_GROUP = 0, 1, 2, 3
#: The sites: the torso's top, the hip, the knees and the tips (the paper's `joint_positions`).
SITES = ("torso_top", "hip", "knee_L", "tip_L", "knee_R", "tip_R")
KEYFRAMES = ("standing", "walk_start")
#: The standing keyframe's legs, rad: spread forward and back by this from the knee-bent posture.
STAND_SPREAD = 0.25
#: The rotational inertia MuJoCo gets where a link has none, kg m^2.
TINY_INERTIA = "1e-6"
#: Radius of the tips' contact spheres, m, centred on the tips: the benchmark's, and the matched ground's,
#: which lies that much below the terrain, so that a sphere's distance to it is the tip's (Eq. 5's y').
TIP_RADIUS, MATCHED_TIP_RADIUS = 0.005, 0.01
#: The height field's grid step, m, its half width across the plane of motion, m, and its base's depth, m.
#: MuJoCo collides a sphere with each grid triangle it reaches, so that a tip near a grid line touches
#: two and the matched ground is twice as stiff there: on the data set's terrain (segments of 0.1-0.3 m)
#: the robot walks on a 5 cm grid and falls on a 1 cm one (scripts/export_numbers.py measures both, and
#: how often a touching tip is on two triangles: results/export_numbers.md).
HFIELD_DX, HFIELD_HALF_WIDTH, HFIELD_BASE = 0.05, 0.5, 0.1
#: The plane of motion lies this far inside the height field's edge (m), where each grid cell's diagonal
#: crosses it within dx / 20 of a grid line: a tip between grid lines touches one triangle, not two.
HFIELD_EDGE = 0.05
#: At most this many height-field columns (a 10 km terrain at 1 cm).
MAX_HFIELD_COLUMNS = 1_000_000
#: Contact impedance of the matched ground: MuJoCo's smallest (mjMINIMP). With it, MuJoCo's soft contact
#: is a spring-damper on the constraint force, off by a relative 1e-4 (`contact_constants`).
CONTACT_IMPEDANCE = 1.0e-4
#: Friction of the matched ground: MuJoCo's elliptic cone, the friction rows made this much harder than the
#: normal row (`impratio`), and their damping, 1/s: a standing tip's creep is in results/export_numbers.md.
IMPRATIO, FRICTION_DAMPING = 1.0e6, 1000.0
#: MuJoCo's integrators by the names `mjcf` takes.
INTEGRATORS = ("RK4", "Euler", "implicit", "implicitfast")

_STEP = Interval(gt=0.0, le=0.1)


def to_qpos(q: ArrayLike) -> np.ndarray:
    """MuJoCo's qpos (or qvel) of bipedsym's q (or q'), q : (..., 7) -> (..., 7) in `JOINTS` order."""
    q = np.asarray(q, dtype=float)
    return q[..., list(QPOS_FROM_Q)] * np.array(QPOS_SIGN)


def from_qpos(qpos: ArrayLike) -> np.ndarray:
    """bipedsym's q of MuJoCo's qpos (or q' of qvel), (..., 7) -> (..., 7); the inverse of `to_qpos`."""
    qpos = np.asarray(qpos, dtype=float)
    q = np.empty_like(qpos)
    q[..., list(QPOS_FROM_Q)] = qpos * np.array(QPOS_SIGN)
    return q


def servo_targets(q: ArrayLike) -> np.ndarray:
    """The servos' ctrl (..., 4), rad, that hold the joints of q (..., 7) where they are."""
    q = np.asarray(q, dtype=float)
    return q[..., list(CTRL_FROM_Q)] * np.array(CTRL_SIGN)


def _inertia(value: float) -> list[float]:
    """diaginertia of a link turning about y: (I, I, tiny) of a slender rod along z, all tiny where I = 0."""
    tiny = float(TINY_INERTIA)
    return [tiny] * 3 if value == 0 else [value, value, tiny]


def hfield_heights(terrain: Terrain, dx: float = HFIELD_DX) -> tuple[np.ndarray, np.ndarray]:
    """The height field's columns: abscissae x (n,) m, evenly spaced by about `dx` m from the
    terrain's first point to its last, and the terrain's heights there (n,) m."""
    if not isinstance(terrain, Terrain):
        raise TypeError(f"terrain must be a bipedsym Terrain, got {type(terrain).__name__}")
    dx = Interval(gt=0.0, le=1.0).check("hfield_dx", dx, "m", "height-field grid step")
    lo, hi = float(terrain.points[0, 0]), float(terrain.points[-1, 0])
    n = math.ceil((hi - lo) / dx) + 1
    if n > MAX_HFIELD_COLUMNS:
        raise ValueError(f"a height field of the terrain from x == {lo:g} to {hi:g} m at hfield_dx == {dx:g} m "
                         f"needs {n} columns, more than MAX_HFIELD_COLUMNS == {MAX_HFIELD_COLUMNS}: coarsen "
                         f"hfield_dx or shorten the terrain")
    x = np.linspace(lo, hi, n)
    return x, terrain.height(x)


def contact_constants(cp: ContactParams, inverse_weight: float) -> dict[str, Any]:
    """MuJoCo's pair constants for bipedsym's ground `cp` at a tip of inverse weight `inverse_weight`
    (1/kg, MuJoCo's `body_invweight0` of the shank: the diagonal it approximates the contact space's
    inverse mass by).

    MuJoCo's soft constraint gives the contact force f = (A + R)^-1 (a_ref - a0), a_ref = -b v - k d r,
    with R = (1 - d)/d w (w the inverse weight) and, for solref = (-K, -B) given directly, k = K/d^2
    and b = B/d. At the smallest impedance d, R >> A and f ~ -(B v + K r)/w - d a0/w: a spring-damper
    of stiffness K/w and damping B/w on the normal force, clipped at 0 as Eq. 5 is; so K = k_y w,
    B = b_y w. MuJoCo's friction has no spring to an anchor (Eq. 6): its rows, `IMPRATIO` times
    harder than the normal one, hold the tangential velocity near 0 (damping `FRICTION_DAMPING` 1/s)
    within one coefficient's cone; it is mu_s, where bipedsym's tips start sliding."""
    w = float(inverse_weight)
    stiffness, damping = cp.k_y * w, cp.b_y * w
    d = CONTACT_IMPEDANCE
    return {"condim": 3, "friction": [cp.mu_s, cp.mu_s, 0.0, 0.0, 0.0],
            "solref": [-stiffness, -damping], "solreffriction": [-stiffness, -FRICTION_DAMPING * d],
            "solimp": [d, d, 0.001, 0.5, 2.0]}


def spec(p: Params, integrator: str = "RK4", step_dt: float = STEP_DT, *, contact: ContactParams | None = None,
         terrain: Terrain | None = None, motors: bool = False, hfield_dx: float = HFIELD_DX) -> mujoco.MjSpec:
    """The biped as a `mujoco.MjSpec` (compiled once, so MuJoCo has validated it), parameters `p`,
    integrated by MuJoCo's `integrator` (`INTEGRATORS`) with the step `step_dt` s. The defaults are
    the benchmark's robot: position servos, MuJoCo's default contact, a flat floor. `contact`
    (a `ContactParams`): the contact pairs that mimic that ground (`contact_constants`); `terrain`:
    the ground as a height field (`hfield_heights`, grid step `hfield_dx` m); motors=True: the four
    torque motors (ctrl[4:8] = M, N m) beside the servos. See the module docstring."""
    import mujoco

    if not isinstance(p, Params):
        raise TypeError(f"p must be a bipedsym Params, got {type(p).__name__}")
    choice(integrator, "integrator", INTEGRATORS)
    step_dt = _STEP.check("step_dt", step_dt, "s", "integration step")
    if contact is not None and not isinstance(contact, ContactParams):
        raise TypeError(f"contact must be a bipedsym ContactParams or None, got {type(contact).__name__}")
    if not isinstance(motors, bool):
        raise TypeError(f"motors must be True or False, got {motors!r}")
    columns = None if terrain is None else hfield_heights(terrain, hfield_dx)

    s = mujoco.MjSpec()
    s.modelname = "bipedsym five-link"
    s.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE  # visual geoms weigh nothing
    s.option.timestep = step_dt
    s.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
    s.option.gravity = [0.0, 0.0, -p.g]
    if contact is not None:
        s.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        s.option.impratio = IMPRATIO
    # the benchmark's geoms collide by contype/conaffinity; the matched ground only through its pairs
    tip_type, ground_affinity = (0, 0) if contact is not None else (1, 1)
    # the matched ground lies a sphere's radius low: a sphere's distance to it is its centre's, the tip's, height
    sunk = 0.0 if contact is None else MATCHED_TIP_RADIUS
    world = s.worldbody
    if columns is None:
        ground = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[100.0, 100.0, 0.1],
                                pos=[0, 0, -sunk], contype=0, conaffinity=ground_affinity)
    else:
        x, h = columns
        low, span = float(h.min()), float(np.ptp(h))
        s.add_hfield(name="terrain", nrow=2, ncol=len(x),
                     size=[(x[-1] - x[0]) / 2, HFIELD_HALF_WIDTH, max(span, 1e-9), HFIELD_BASE],
                     userdata=np.tile((h - low) / span if span > 0 else np.zeros_like(h), 2).tolist())
        ground = world.add_geom(name="terrain", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain",
                                pos=[(x[0] + x[-1]) / 2, HFIELD_HALF_WIDTH - HFIELD_EDGE, low - sunk], contype=0,
                                conaffinity=ground_affinity)
    del ground

    def visual(body, name: str, bottom: float, top: float, radius: float) -> None:
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, bottom, 0, 0, top],
                      size=[radius, 0, 0], contype=0, conaffinity=0, group=VISUAL_GROUP, density=0.0,
                      rgba=[0.6, 0.6, 0.7, 1.0])

    def point_mass(body, name: str, z: float, mass: float) -> None:
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=[0, 0, z],
                      size=[0.02 * (mass / p.m0) ** (1 / 3) + 0.02, 0, 0], contype=0, conaffinity=0,
                      group=VISUAL_GROUP, density=0.0, rgba=[0.8, 0.3, 0.2, 1.0])

    torso = world.add_body(name="torso", pos=[0, 0, 0])
    torso.add_joint(name="x0", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    torso.add_joint(name="y0", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    torso.add_joint(name="alpha", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
    torso.mass, torso.ipos, torso.inertia, torso.explicitinertial = p.m0, [0, 0, 0], _inertia(p.I0), True
    visual(torso, "torso_link", -p.r0, p.l0 - p.r0, 0.05)
    point_mass(torso, "torso_mass", 0.0, p.m0)
    torso.add_site(name="torso_top", pos=[0, 0, p.l0 - p.r0])
    torso.add_site(name="hip", pos=[0, 0, -p.r0])
    radius = TIP_RADIUS if contact is None else MATCHED_TIP_RADIUS
    for side in ("L", "R"):
        thigh = torso.add_body(name=f"thigh_{side}", pos=[0, 0, -p.r0])
        thigh.add_joint(name=f"hip_{side}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
        thigh.mass, thigh.ipos, thigh.inertia, thigh.explicitinertial = p.m1, [0, 0, -p.r1], _inertia(p.I1), True
        visual(thigh, f"thigh_{side}_link", -p.l1, 0.0, 0.035)
        point_mass(thigh, f"thigh_{side}_mass", -p.r1, p.m1)
        thigh.add_site(name=f"knee_{side}", pos=[0, 0, -p.l1])
        shank = thigh.add_body(name=f"shank_{side}", pos=[0, 0, -p.l1])
        shank.add_joint(name=f"knee_{side}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
        shank.mass, shank.ipos, shank.inertia, shank.explicitinertial = p.m2, [0, 0, -p.r2], _inertia(p.I2), True
        visual(shank, f"shank_{side}_link", -p.l2, 0.0, 0.025)
        point_mass(shank, f"shank_{side}_mass", -p.r2, p.m2)
        shank.add_site(name=f"tip_{side}", pos=[0, 0, -p.l2])
        shank.add_geom(name=f"tip_{side}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0],
                       pos=[0, 0, -p.l2], contype=tip_type, conaffinity=0, group=CONTACT_GROUP)

    for name, joint in zip(SERVOS, ACTUATORS, strict=True):
        a = s.add_actuator(name=name, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT, group=SERVO_GROUP)
        if hasattr(a, "set_to_position"):  # MuJoCo >= 3.3: <position>'s own settings (ctrl read as a position)
            a.set_to_position(kp=KP, kv=KD)
        else:  # the same gains and bias, by hand
            a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_AFFINE
            a.gainprm[0], a.biasprm[1], a.biasprm[2] = KP, -KP, -KD  # force = KP (ctrl - qpos) - KD qvel
    if motors:
        for name, joint, sign in zip(MOTORS, ACTUATORS, CTRL_SIGN, strict=True):
            a = s.add_actuator(name=name, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT, group=MOTOR_GROUP)
            a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_NONE
            a.gainprm[0], a.gear[0] = 1.0, sign  # joint torque = sign * ctrl: M as it enters b

    flat = Terrain.flat() if terrain is None else terrain
    # MuJoCo's default contact touches the tip spheres' surface: the keyframes stand a radius up, the
    # spheres on the ground (the matched ground already lies a radius low)
    _add_keyframes(s, p, flat, motors, lift=TIP_RADIUS if contact is None else 0.0)
    model = s.compile()  # MuJoCo's validation; the inverse weights the matched contact needs
    if contact is not None:
        geom = "floor" if columns is None else "terrain"
        for side in ("L", "R"):
            w = float(model.body_invweight0[model.body(f"shank_{side}").id, 0])
            s.add_pair(name=f"tip_{side}_ground", geomname1=f"tip_{side}", geomname2=geom,
                       **contact_constants(contact, w))
        s.compile()
    return s


def _add_keyframes(s: mujoco.MjSpec, p: Params, terrain: Terrain, motors: bool, lift: float = 0.0) -> None:
    """The `KEYFRAMES`, at rest on `terrain` (raised by `lift` m: the tips' spheres on it), the servos'
    targets holding each posture, the motors at 0."""
    from bipedsym.control.walking import start_state
    from bipedsym.model import equations

    q, _ = equations.standing_state(p, spread=STAND_SPREAD)
    tips = equations.foot_positions(q, p)
    q[1] += max(terrain.height_at(tips[0]) - tips[1], terrain.height_at(tips[2]) - tips[3])  # the lower tip on it
    for name, (qk, qdk) in zip(KEYFRAMES, ((q, np.zeros(7)), start_state(p, terrain)), strict=True):
        qk = qk + np.eye(7)[1] * lift  # y0
        ctrl = servo_targets(qk).tolist() + ([0.0] * 4 if motors else [])
        s.add_key(name=name, qpos=to_qpos(qk).tolist(), qvel=to_qpos(qdk).tolist(), ctrl=ctrl)


def mjcf(p: Params, integrator: str, step_dt: float, **options: Any) -> str:
    """MJCF (XML text) of `spec(p, integrator, step_dt, **options)`: with no options the
    benchmark's robot (position servos, MuJoCo's default contact, flat floor); `bipedsym export`
    writes it with motors=True and contact=ContactParams(). MuJoCo writes 6 significant digits: a
    RuntimeWarning names each parameter of `p` that loses digits (`spec` keeps them all)."""
    text = spec(p, integrator, step_dt, **options).to_xml()
    rounded = [f"{name} == {v!r} is written {float(f'{v:.6g}')!r}" for name in p.names()
               if abs((v := getattr(p, name)) - float(f"{v:.6g}")) > 1e-12 * abs(v)]  # not 0.8999999999999999
    if rounded:
        warnings.warn(f"MuJoCo's XML writer keeps 6 significant digits: {'; '.join(rounded)}; the model of "
                      f"bipedsym.model.mjcf.spec(...).compile() keeps every digit", RuntimeWarning, stacklevel=2)
    return text


def motors_only(model: mujoco.MjModel) -> mujoco.MjModel:
    """Switch the servos off (their actuator group, `SERVO_GROUP`): only the motors act. Returns `model`."""
    if model.nu != len(SERVOS) + len(MOTORS):
        raise ValueError(f"the model has {model.nu} actuators; a model with motors has "
                         f"{len(SERVOS) + len(MOTORS)} (build it with motors=True)")
    model.opt.disableactuator |= 1 << SERVO_GROUP
    return model


def drive(model: mujoco.MjModel, controller, q0, qd0, duration: float,
          sample_dt: float = SAMPLE_DT, *, observe=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run a bipedsym controller on the MuJoCo robot through its motors, servos off.

    `controller(t, q, qd)` is called every `sample_dt` s with bipedsym's coordinates, as `simulate`
    calls it, and returns 4 moments (N m) or a `JointCommand`, whose PD law is evaluated from
    MuJoCo's state at every step of `model.opt.timestep` (held over a step's RK4 stages, where
    `simulate` evaluates it at each stage). From q0, qd0 (7,) for `duration` s. `observe(data)`, if
    given, is called with MuJoCo's `MjData` at the end of each sample (its contacts, forces, ...).
    Returns t (n,) s, q (n, 7), qd (n, 7) at the samples, the start included."""
    import mujoco

    from bipedsym.sim.command import command_vector

    motors_only(model)
    dt = float(model.opt.timestep)
    per_sample = round(Interval(gt=0.0).check("sample_dt", sample_dt, "s") / dt)
    if per_sample < 1 or not math.isclose(per_sample * dt, sample_dt, rel_tol=1e-9):
        raise ValueError(f"sample_dt == {sample_dt:g} s must be a whole number of the model's steps of {dt:g} s")
    n = round(Interval(gt=0.0).check("duration", duration, "s") / sample_dt)
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = to_qpos(q0), to_qpos(qd0)
    mujoco.mj_forward(model, data)
    ts, qs, qds = np.arange(n + 1) * sample_dt, np.empty((n + 1, 7)), np.empty((n + 1, 7))
    qs[0], qds[0] = from_qpos(data.qpos), from_qpos(data.qvel)
    motors = slice(len(SERVOS), len(SERVOS) + len(MOTORS))
    for k in range(n):
        c = command_vector(controller(ts[k], qs[k], qds[k]), ts[k])  # [target, kp, kd, feedforward, limit] x 4
        target, kp, kd, ff, limit = c.reshape(5, 4)
        for _ in range(per_sample):
            q, qd = from_qpos(data.qpos), from_qpos(data.qvel)
            data.ctrl[motors] = np.clip(ff + kp * (target - q[3:]) - kd * qd[3:], -limit, limit)
            mujoco.mj_step(model, data)
        qs[k + 1], qds[k + 1] = from_qpos(data.qpos), from_qpos(data.qvel)
        if observe is not None:
            observe(data)
    return ts, qs, qds
