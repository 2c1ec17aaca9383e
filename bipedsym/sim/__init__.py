"""Simulation on uneven ground: the ground and its contact law (`ground`), integrators as checked
tableaux (`integrators`), the closed-loop vector field (`vector_field`), one compiled sample period
in C (`compiled`), and the run loop with its commands, stop conditions and trajectories (`run`).
"""

from bipedsym.sim.command import JointCommand
from bipedsym.sim.ground import ContactParams, Terrain
from bipedsym.sim.run import FallLimits, Outcome, Trajectory, simulate, simulate_batch

__all__ = ["ContactParams", "FallLimits", "JointCommand", "Outcome", "Terrain", "Trajectory", "simulate",
           "simulate_batch"]
