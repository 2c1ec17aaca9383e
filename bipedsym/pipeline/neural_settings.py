"""How `make neural` trains and judges the neural simulator: `NeuralSettings`, the ``[neural]`` section
of a settings file (``bipedsym neural --config FILE``); apart from the training (which needs torch) so
that a settings file is read and checked without it."""

from __future__ import annotations

from dataclasses import dataclass

from bipedsym._settings import Settings, integer, number_list, quantity, seed_list
from bipedsym.pipeline.dataset import parse_seeds
from bipedsym.sim.run import SAMPLE_DT


@dataclass(frozen=True, kw_only=True)
class NeuralSettings(Settings):
    """How `make neural` trains the neural simulator (the ``[neural]`` section of a settings file)."""

    seed: int = integer(0, "seed of every draw (starts, speeds, perturbations, weights)", ge=0)
    train_seeds: tuple[int, ...] = seed_list(tuple(range(1000, 1032)), "terrain seeds of the training walks",
                                             parse=parse_seeds, most=10_000, empty=False)
    amplitudes: tuple[float, ...] = number_list((0.01, 0.02, 0.03), "m", "terrain roughness drawn for each walk",
                                                ge=0, le=0.1)
    duration: float = quantity(60.0, "s", "length of each physics training walk", gt=0, le=600)
    perturbed_share: float = quantity(0.75, "-", "share of the physics walks with perturbed commands", ge=0, le=1)
    target_sd: float = quantity(0.02, "rad", "standard deviation of the target perturbation", ge=0, le=0.5)
    feedforward_sd: float = quantity(3.0, "N m", "standard deviation of the feedforward perturbation", ge=0, le=100)
    gain_sd: float = quantity(0.1, "-", "log-normal spread of the kp and kd factors", ge=0, le=1)
    speed_min: float = quantity(0.75, "m/s", "slowest target speed drawn for a walk", ge=0, le=2)
    speed_max: float = quantity(1.0, "m/s", "fastest target speed drawn for a walk", ge=0, le=2)
    startup_runs: int = integer(512, "extra short physics runs from perturbed standing starts (the drop onto the "
                                "ground and the first steps, which every closed-loop walk must get through)",
                                ge=0, le=100_000)
    startup_duration: float = quantity(0.4, "s", "length of each start-up run", gt=0, le=10)
    noise_rows: int = integer(100_000, "rows of the physics walks repeated with their state perturbed and "
                              "relabelled by the physics (states just off the walks' own)", ge=0, le=10_000_000)
    noise_scale: float = quantity(0.1, "-", "the perturbation of q' as a fraction of each rate's spread over the "
                                  "walks (q: a twentieth of that)", ge=0, le=1)
    width: int = integer(96, "hidden units per layer", ge=1, le=4096)
    depth: int = integer(3, "hidden layers", ge=1, le=16)
    epochs: int = integer(20, "Adam epochs per fit", ge=1, le=10_000)
    batch: int = integer(1024, "rows per Adam step", ge=1, le=1_000_000)
    learning_rate: float = quantity(2e-3, "-", "peak learning rate of the one-cycle schedule", gt=0, le=1)
    rounds: int = integer(4, "rounds of data aggregation (closed-loop visits relabelled by the physics)", ge=0,
                          le=100)
    visit_robots: int = integer(32, "closed-loop runs of the model per round", ge=1, le=10_000)
    visit_duration: float = quantity(20.0, "s", "length of each closed-loop run", gt=0, le=600)
    rollout_epochs: int = integer(0, "epochs of the multi-step fit after the rounds (0: none)", ge=0, le=1000)
    rollout_horizon: int = integer(10, "samples the multi-step fit rolls the model forward", ge=1, le=1000)
    rollout_learning_rate: float = quantity(1e-4, "-", "Adam's learning rate in the multi-step fit", gt=0, le=1)
    validation_seeds: tuple[int, ...] = seed_list(tuple(range(900, 908)), "terrain seeds on which each round's "
                                                  "model walks in closed loop; the one that walks longest is kept",
                                                  parse=parse_seeds, most=10_000)
    validation_duration: float = quantity(60.0, "s", "length of the validation walks", gt=0, le=600)
    validation_tiebreak: float = quantity(0.0, "m", "final roughness of a second validation walk on each seed, "
                                          "whose samples decide between fits that walk equally far at "
                                          "eval_amplitude (0: none)", ge=0, le=0.1)
    eval_seeds: tuple[int, ...] = seed_list(tuple(range(5000, 5050)), "unseen terrain seeds of the judgement "
                                            "(never used in training or tuning)", parse=parse_seeds, most=10_000,
                                            empty=False)
    eval_amplitude: float = quantity(0.02, "m", "final roughness of the judgement's walks", ge=0, le=0.1)
    eval_duration: float = quantity(60.0, "s", "length of the judgement's walks", gt=0, le=600)
    touchdown_seeds: int = integer(2, "of the judgement's seeds, how many (the first) get the touch-down to "
                                   "touch-down study", ge=0, le=10_000)

    what = "neural setting"
    order = (("speed_min", "speed_max", "the slowest speed cannot exceed the fastest"),)

    def validate(self) -> None:
        """The fields' rules, and across them: the judgement's seeds unseen (in neither the training nor
        the validation seeds), at most as many touch-down seeds as judgement seeds, a multi-step horizon
        shorter than the training walks."""
        super().validate()
        for name in ("train_seeds", "validation_seeds"):
            shared = sorted(set(self.eval_seeds) & set(getattr(self, name)))
            if shared:
                raise ValueError(f"NeuralSettings.eval_seeds and {name} share {shared[:10]}: the judgement's "
                                 "seeds must be unseen in training and validation")
        if self.touchdown_seeds > len(self.eval_seeds):
            raise ValueError(f"NeuralSettings.touchdown_seeds == {self.touchdown_seeds} exceeds the "
                             f"{len(self.eval_seeds)} eval_seeds")
        samples = round(self.duration / SAMPLE_DT)
        if self.rollout_epochs and self.rollout_horizon >= samples:
            raise ValueError(f"NeuralSettings.rollout_horizon == {self.rollout_horizon} samples must be shorter "
                             f"than a training walk ({samples} samples of duration == {self.duration} s)")
