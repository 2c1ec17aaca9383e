"""The robot for MuJoCo: an MJCF of the five-link biped, and how its joints map onto q.

MuJoCo is three-dimensional; the robot moves in its x-z plane (bipedsym's y is MuJoCo's z, up)::

    torso  slide x0 (along x), slide y0 (along z), hinge alpha (about +y), at the torso's centre of mass
    hip_L, hip_R     hinges about +y, r0 below the torso's centre of mass
    knee_L, knee_R   hinges about +y, l1 below the hip
    tip_L, tip_R     spheres of 5 mm radius, l2 below the knee: the only geoms that touch the floor

A MuJoCo hinge about +y turns a hanging link backward, the way the paper's absolute angles turn,
so the torso's hinge is alpha, a hip's is -beta and a knee's is +gamma. In MuJoCo's joint order
(`JOINTS`)::

    qpos = [x0, y0, alpha, -beta_L, gamma_L, -beta_R, gamma_R]       (`to_qpos`; qvel alike)
    ctrl = [-beta_L, -beta_R, gamma_L, gamma_R] targets, rad         (`ACTUATORS`, position servos)

The links are point masses at the paper's r0, r1, r2 (MuJoCo needs a positive inertia: 1e-6 kg m^2
where `Params` has I = 0; a link inertia I > 0 is the link's inertia about y, the axis it turns
about). The four actuators are PD position servos (kp `KP` N m/rad, kv `KD` N m s/rad), the
benchmark's joint controller; ground contact is MuJoCo's own, not bipedsym's spring-damper.
"""

from __future__ import annotations

import numpy as np

from bipedsym.model.params import Params

#: Gains of the position actuators: N m/rad and N m s/rad (the benchmark's PD joint controller).
KP, KD = 2000.0, 3.0
#: MuJoCo's joints in qpos order, and where each takes its value from q: qpos[i] = SIGN[i] * q[FROM_Q[i]].
JOINTS = ("x0", "y0", "alpha", "hip_L", "knee_L", "hip_R", "knee_R")
QPOS_FROM_Q, QPOS_SIGN = (0, 1, 2, 3, 5, 4, 6), (1.0, 1.0, 1.0, -1.0, 1.0, -1.0, 1.0)
#: The actuators in ctrl order, and the coordinate each one's target stands for: ctrl[i] = SIGN[i] * q[FROM_Q[i]].
ACTUATORS = ("hip_L", "hip_R", "knee_L", "knee_R")
CTRL_FROM_Q, CTRL_SIGN = (3, 4, 5, 6), (-1.0, -1.0, 1.0, 1.0)
#: The rotational inertia MuJoCo gets where a link has none, kg m^2.
TINY_INERTIA = "1e-6"


def to_qpos(q) -> np.ndarray:
    """MuJoCo's qpos (or qvel) of bipedsym's q (or q'), q : (..., 7) -> (..., 7) in `JOINTS` order."""
    q = np.asarray(q, dtype=float)
    return q[..., list(QPOS_FROM_Q)] * np.array(QPOS_SIGN)


def from_qpos(qpos) -> np.ndarray:
    """bipedsym's q of MuJoCo's qpos (or q' of qvel), (..., 7) -> (..., 7); the inverse of `to_qpos`."""
    qpos = np.asarray(qpos, dtype=float)
    q = np.empty_like(qpos)
    q[..., list(QPOS_FROM_Q)] = qpos * np.array(QPOS_SIGN)
    return q


def _inertia(value: float) -> str:
    """diaginertia of a link turning about y: (I, I, tiny) of a slender rod along z, all tiny where I = 0."""
    if value == 0:
        return f"{TINY_INERTIA} {TINY_INERTIA} {TINY_INERTIA}"
    return f"{value!r} {value!r} {TINY_INERTIA}"


def mjcf(p: Params, integrator: str, step_dt: float) -> str:
    """MJCF (XML text) of the biped with parameters `p`, integrated by MuJoCo's `integrator`
    ("RK4", "Euler", "implicit", "implicitfast") with the step `step_dt` s. Point-mass links with
    1e-6 kg m^2 inertias where p has none (MuJoCo needs > 0); see the module docstring for the joints."""

    def leg(side):
        return f"""
      <body name="thigh_{side}" pos="0 0 {-p.r0}">
        <joint name="hip_{side}" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 {-p.r1}" mass="{p.m1}" diaginertia="{_inertia(p.I1)}"/>
        <body name="shank_{side}" pos="0 0 {-p.l1}">
          <joint name="knee_{side}" type="hinge" axis="0 1 0"/>
          <inertial pos="0 0 {-p.r2}" mass="{p.m2}" diaginertia="{_inertia(p.I2)}"/>
          <geom name="tip_{side}" type="sphere" size="0.005" pos="0 0 {-p.l2}" contype="1" conaffinity="0"/>
        </body>
      </body>"""

    actuators = "".join(f'<position joint="{j}" kp="{KP}" kv="{KD}"/>' for j in ACTUATORS)
    return f"""
<mujoco model="bipedsym five-link">
  <option timestep="{step_dt}" integrator="{integrator}" gravity="0 0 {-p.g}"/>
  <worldbody>
    <geom name="floor" type="plane" size="100 100 0.1" contype="0" conaffinity="1"/>
    <body name="torso" pos="0 0 0">
      <joint name="x0" type="slide" axis="1 0 0"/>
      <joint name="y0" type="slide" axis="0 0 1"/>
      <joint name="alpha" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0" mass="{p.m0}" diaginertia="{_inertia(p.I0)}"/>{leg("L")}{leg("R")}
    </body>
  </worldbody>
  <actuator>{actuators}</actuator>
</mujoco>"""
