"""Controllers for `bipedsym.simulate`: the walking controller that makes the data set (`walking`)
and the tracker that replays an optimised gait (`tracking`)."""

from bipedsym.control.tracking import GaitTracker, check_in_simulator
from bipedsym.control.walking import WalkGains, WalkingController, start_state

__all__ = ["GaitTracker", "WalkGains", "WalkingController", "check_in_simulator", "start_state"]
