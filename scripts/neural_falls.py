"""Why the neural simulator's walks fall: from the neural walk's own state some seconds before its fall, the
physics continues with a copy of the same controller; does it fall too?

    python scripts/neural_falls.py --model results/neural_sim --judgement results/neural_sim.json

For each seed the judgement records as fallen in the model (`summary.neural_ended_early`), the model's walk is run
again to each fork time (the same bits as the judgement's: its recorded body and ground, `params` and `contact`, and
the walking controller's gains, the model's recorded ones or the defaults, as the judgement walks it), then both
dynamics continue from its state, contact state and controller state to 60 s. A missing or damaged file is one line
on stderr and exit status 2. A physics continuation that walks on means the model's state there was still
recoverable: the fall comes from the model's error after the fork. Prints one line per seed and fork.
docs/neural-simulator.md ("Why the falls") quotes its output.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys

import numpy as np

import bipedsym
from bipedsym import ContactParams, Params, simulate
from bipedsym.control.walking import WalkGains
from bipedsym.pipeline.dataset import DatasetSettings, WalkSetup
from bipedsym.sim.run import SAMPLE_DT
from bipedsym.sim.vector_field import ANCHOR, N_CONTACT, TOUCHING


class _Later:
    """A controller called with the time since the fork; hands it the walk's time."""

    def __init__(self, controller, t0: float):
        self.controller, self.t0 = controller, t0

    def __call__(self, t, q, qd):
        return self.controller(t + self.t0, q, qd)


def _inputs(model_folder: str, judgement: str):
    """The model, the judgement's evaluation, its body, ground and the walk's gains; a ValueError
    naming the file that is missing or is not what it should be."""
    try:
        model = bipedsym.load_surrogate(model_folder)
    except (OSError, ValueError) as exc:
        raise ValueError(f"--model {model_folder}: {exc}") from None
    try:
        with open(judgement) as f:
            doc = json.load(f)
        result = doc["evaluation"]
        p, cp = Params.from_mapping(doc["params"]), ContactParams.from_mapping(doc["contact"])
    except OSError as exc:
        raise ValueError(f"--judgement {judgement}: {exc.strerror or exc}; `make neural` writes it") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"--judgement {judgement} is not a neural simulator's judgement ({exc!r})") from None
    recorded = getattr(model, "meta", {}).get("gains")
    gains = WalkGains.from_mapping(recorded) if isinstance(recorded, dict) else WalkGains()
    return model, result, p, cp, gains


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="results/neural_sim")
    parser.add_argument("--judgement", default="results/neural_sim.json")
    parser.add_argument("--before-s", default="4,2,1,0.5", help="fork times before each fall, s")
    args = parser.parse_args(argv)
    try:
        model, result, p, cp, gains = _inputs(args.model, args.judgement)
    except ValueError as exc:
        print(f"neural_falls: {exc}", file=sys.stderr)
        return 2
    amplitude, duration = result["amplitude_m"], result["duration_s"]
    for fall in result["summary"]["neural_ended_early"]:
        seed, fell_at = fall["seed"], fall["after_s"]
        for back in (float(b) for b in args.before_s.split(",")):
            setup = WalkSetup(DatasetSettings(amplitude=amplitude, duration=duration, seed=seed), p, cp, gains)
            n = int(round((fell_at - back) / SAMPLE_DT))
            head = simulate(p, setup.terrain, setup.controller, setup.q0, setup.qd0, n * SAMPLE_DT, contact=cp,
                            dynamics=model)
            k, t_fork = len(head) - 1, len(head) * SAMPLE_DT
            contact0 = np.zeros(N_CONTACT)
            for side in (0, 1):
                contact0[TOUCHING[side]] = head.contact[k, side]
                contact0[ANCHOR[side]] = head.anchor[k, side]
            ends = {}
            for name, dynamics in (("neural", model), ("physics", "physics")):
                tail = simulate(p, setup.terrain, _Later(copy.deepcopy(setup.controller), t_fork), head.q[k],
                                head.qd[k], duration - t_fork, contact=cp, contact0=contact0, dynamics=dynamics)
                ends[name] = (t_fork + (tail.t[-1] if len(tail) else 0.0), str(tail.outcome))
            print(f"seed {seed}, fork at {t_fork:.2f} s ({back:g} s before the model's fall at {fell_at:.2f} s): "
                  f"the model ends at {ends['neural'][0]:.2f} s ({ends['neural'][1]}), the physics from the model's "
                  f"state at {ends['physics'][0]:.2f} s ({ends['physics'][1]})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
