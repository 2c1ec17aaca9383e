"""Simulation on uneven ground: the ground and its contact law (`ground`), integrators as checked
tableaux (`integrators`), the closed-loop vector field (`vector_field`), one compiled sample period
in C (`compiled`), and the run loop with its commands, stop conditions and trajectories, and its stepping form
(`run`: `simulate`, `simulate_batch`, `Simulator`).
"""

from bipedsym.sim.command import JointCommand
from bipedsym.sim.ground import ContactParams, Terrain
from bipedsym.sim.run import FallLimits, Outcome, Simulator, Trajectory, simulate, simulate_batch

__all__ = ["ContactParams", "FallLimits", "JointCommand", "Outcome", "Simulator", "Terrain", "Trajectory", "simulate",
           "simulate_batch"]
