"""Replaying an optimised gait in the simulator: feedforward moments plus PD tracking.

`GaitTracker` turns a `bipedsym.ocp.gait.Gait` (one step, left stance) into a controller for
`simulate`: at time t it looks up the step's phase, swaps the legs on every other step, and returns
a `JointCommand` with the gait's joint angles as targets and its moments as feedforward, so the PD
part only corrects the difference between the rigid-contact optimisation and the compliant ground.
Given the robot and terrain, the phase follows touch-down events and a SIMBICON-style foot-placement
term (c_d, c_v on the centre of mass's deviation from the gait's) corrects the swing hip. The
optimised gait is open-loop unstable (as every such gait): replayed purely by the clock it falls
within three steps; with these two feedbacks it walks several (see `bipedsym ocp`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from bipedsym.sim.command import JointCommand

if TYPE_CHECKING:
    from bipedsym.model.params import Params
    from bipedsym.ocp.gait import Gait
    from bipedsym.sim.ground import Terrain
    from bipedsym.sim.run import Trajectory

_SWAP_JOINTS = [1, 0, 3, 2]  # beta_L, beta_R, gamma_L, gamma_R with the legs exchanged


class GaitTracker:
    """controller(t, q, qd) -> JointCommand replaying `gait` step after step."""

    name = "gait-tracker"

    def __init__(self, gait: Gait, *, kp: float = 300.0, kd: float = 3.0, limit: float = 300.0, p: Params | None = None,
                 terrain: Terrain | None = None, c_d: float = 0.5, c_v: float = 0.3) -> None:
        self.p, self.terrain = p, terrain
        self.c_d, self.c_v = c_d, c_v
        if p is not None:
            from bipedsym import model

            com = model.center_of_mass(gait.q, p)
            self.d_ref = com[:, 0] - model.foot_positions(gait.q, p)[:, 0]  # COM ahead of the stance tip
            self.v_ref = model.center_of_mass_velocity(gait.q, gait.qd, p)[:, 0]
        self.step, self.t_start = 0, 0.0
        self.t_step = float(gait.t[-1])
        self.t = gait.t
        self.joints = gait.q[:, 3:]
        self.rates = gait.qd[:, 3:]
        self.M = gait.M.copy()
        self.M[0] = self.M[1]  # backward Euler: node 0's moment never acts; hold the first interval's
        self.kp, self.kd, self.limit = kp, kd, limit

    def reference(self, t: float, q=None):
        """Joint targets (4,), rates (4,) and moments (4,) of the gait at time t.

        With `p` and `terrain` given, a step ends when its swing tip lands (after 70 % of the step
        time) rather than by the clock: the phase follows the robot, not the other way round."""
        if self.p is None or self.terrain is None or q is None:
            step, tau = divmod(t, self.t_step)
        else:
            from bipedsym._generated import numpy_model

            tau = t - self.t_start
            swing = 2 if self.step % 2 == 0 else 0  # the right tip swings on even steps
            tip = numpy_model.foot_positions(q, self.p.as_array())
            landed = tip[swing + 1] <= self.terrain.height_at(tip[swing])
            if tau >= 1.3 * self.t_step or (tau > 0.7 * self.t_step and landed):
                self.step, self.t_start, tau = self.step + 1, t, 0.0
            step, tau = self.step, min(tau, self.t_step)
        target = np.array([np.interp(tau, self.t, self.joints[:, j]) for j in range(4)])
        rate = np.array([np.interp(tau, self.t, self.rates[:, j]) for j in range(4)])
        M = np.array([np.interp(tau, self.t, self.M[:, j]) for j in range(4)])
        if int(step) % 2:
            target, rate, M = target[_SWAP_JOINTS], rate[_SWAP_JOINTS], M[_SWAP_JOINTS]
        return target, rate, M

    def __call__(self, t, q, qd) -> JointCommand:
        target, rate, M = self.reference(t, q)
        if self.p is not None and (self.c_d or self.c_v):
            # SIMBICON-style foot placement on the swing hip: COM ahead of / faster than the gait's
            # reference -> place the swing foot further forward.
            from bipedsym._generated import numpy_model

            pa = self.p.as_array()
            stance = 0 if self.step % 2 == 0 else 1
            tau = min(t - self.t_start, self.t_step)
            d = numpy_model.center_of_mass(q, pa)[0] - numpy_model.foot_positions(q, pa)[2 * stance]
            v = numpy_model.center_of_mass_velocity(q, qd, pa)[0]
            err = self.c_d * (d - np.interp(tau, self.t, self.d_ref))
            err += self.c_v * (v - np.interp(tau, self.t, self.v_ref))
            target[1 - stance] += err
        return JointCommand(target, self.kp, self.kd, M + self.kd * rate, self.limit)

    def describe(self) -> dict:
        """Name, gains and the gait's step time, JSON-ready."""
        return {"name": self.name, "kp": self.kp, "kd": self.kd, "limit": self.limit, "step_time": self.t_step,
                "c_d": self.c_d, "c_v": self.c_v}


def check_in_simulator(gait: Gait, p: Params, *, duration: float = 10.0,
                       terrain: Terrain | None = None) -> tuple[Trajectory, float]:
    """Simulate the gait tracked on flat ground from its initial state; returns (trajectory, steps walked)."""
    from bipedsym.sim.ground import Terrain
    from bipedsym.sim.run import simulate

    terrain = terrain or Terrain.flat()
    tracker = GaitTracker(gait, p=p, terrain=terrain)
    traj = simulate(p, terrain, tracker, gait.q[0], gait.qd[0], duration)
    steps = (traj.q[-1, 0] - gait.q[0, 0]) / gait.settings["step_length"]
    return traj, float(steps)
