"""Gymnasium environments (the ``gym`` extra: ``pip install 'bipedsym[gym]'``).

    import gymnasium as gym
    import bipedsym.envs  # registers bipedsym/Walk-v0

    env = gym.make("bipedsym/Walk-v0", amplitude=0.02)
    obs, info = env.reset(seed=0)             # a new rough terrain per reset, drawn from the seed
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

`WalkEnv` is the data set's walk as a control problem: the robot on the data set's rough ground
(`bipedsym.pipeline.dataset.make_terrain`), standing at the walking controller's start, driven by the
four joint moments. It steps `bipedsym.Simulator` (simulate's compiled loop), so an episode is the
same bits as `simulate` with the same moments. ``dynamics=`` puts the neural simulator of `make
neural` in place of the physics (``gym.make("bipedsym/Walk-v0", dynamics="results/neural_sim",
joint_damping=2.0)``): the same spaces, observations and rewards, the same bits as `simulate(...,
dynamics=model)` with the same commands; docs/simulation.md says what that model is and is not.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from bipedsym._settings import Interval
from bipedsym.model.equations import COORDINATES
from bipedsym.model.params import Params
from bipedsym.sim.command import JointCommand
from bipedsym.sim.ground import ContactParams, Terrain
from bipedsym.sim.run import SAMPLE_DT, FallLimits, Simulator
from bipedsym.sim.vector_field import JOINTS

#: The observation's entries, in order (SI units: m, rad, m/s, rad/s; touching 0 or 1; the ground's
#: height under the torso centre, m).
OBSERVATION = (*COORDINATES, *(f"{c}_dot" for c in COORDINATES), "touching_L", "touching_R", "ground_height")
#: The action's entries: the joint moments, N m (the paper's M_L1, M_R1, M_L2, M_R2: hips, then knees).
ACTION = ("M_L1", "M_R1", "M_L2", "M_R2")
#: What `WalkEnv`'s ``out_of_domain=`` may be: how a learned dynamics' domain exit ends the episode.
OUT_OF_DOMAIN = ("truncate", "terminate")


def _resolve_dynamics(dynamics):
    """What `WalkEnv`'s ``dynamics=`` stands for: "physics" as it is, a learned model (a
    `bipedsym.learn.neural_sim.NeuralSimulator`) as it is, a folder (str or Path) the model loaded
    from it (`bipedsym.load_surrogate`). A folder without a neural simulator's manifest is refused,
    naming it; anything else is refused by `bipedsym.Simulator` as `simulate` refuses it."""
    if isinstance(dynamics, str) and dynamics == "physics":
        return dynamics
    if isinstance(dynamics, str | Path):
        manifest = Path(dynamics) / "neural_sim.json"
        if not manifest.is_file():
            raise ValueError(f"dynamics == {str(dynamics)!r}: no neural simulator there (no {manifest}); must be "
                             "'physics', a NeuralSimulator or the folder `make neural` writes (results/neural_sim)")
        from bipedsym import load_surrogate

        return load_surrogate(dynamics)
    return dynamics


class WalkEnv(gym.Env):
    """Walk forward on rough ground by the four joint moments (``bipedsym/Walk-v0``).

    - **Action** (4,) float64: the joint moments `ACTION`, N m, each in [-max_moment, max_moment]
      (clipped to it), held over `samples_per_step` samples of 5 ms. With `joint_damping` kd > 0
      the joints feel M = a − kd q̇_joint (the `JointCommand` with kp = 0, kd, feedforward a, limit
      max_moment and the step's starting angles as targets: the physics evaluates it at every
      integration step, a learned model reads its terms as inputs).
    - **Observation** (17,) float64: `OBSERVATION` — q (7,), q̇ (7,), whether each tip touches the
      ground, and the ground's height under the torso centre.
    - **Reward** per step: forward_weight × the torso centre's mean forward speed over the step (m/s)
      + healthy_reward unless the step is terminated − ctrl_cost_weight × Σ a² (N² m²), a the
      clipped action, as MuJoCo's Walker2d charges its controls. With `joint_damping` 0, a is the
      applied moment; with kd > 0 the damping's part (−kd q̇, a passive joint damping, as
      MuJoCo's) is not charged.
    - **Terminated** when the run ends as `simulate` ends it (a fall: torso centre too low or tilted
      too far, `limits`; or diverged), `info["outcome"]` "fell" or "diverged" and `info["message"]`
      why. **Truncated** at `duration` s (the terrain is built for a walk of that long at the walking
      controller's target speed, and 25 % more).
    - **The model's domain exit** (a learned dynamics): a sample whose start lies outside the
      model's domain is not taken, `info["outcome"]` "diverged", `info["out_of_domain"]` True, the
      message naming the input, its value and the domain. It is the model's limit, not a state of
      the task, so by default (``out_of_domain="truncate"``) the episode is **truncated**: a learner
      bootstraps from the last observation, and the step keeps its alive bonus (its reward counts
      the samples before it). ``out_of_domain="terminate"`` ends it as a fall instead.
    - **reset(seed=)** draws a terrain seed from the environment's generator (`info["terrain_seed"]`)
      and starts standing at rest (`bipedsym.control.walking.start_state`); ``options={"terrain_seed":
      s}`` picks the terrain.
    - **render** (``render_mode="rgb_array"``): the stick figure of the data set's animation.

    Arguments: `amplitude` the final roughness, m (height standard deviation; 0 is flat); `p`,
    `contact`, `limits` as for `simulate`; `dynamics` "physics" (default), a learned model
    (`bipedsym.load_surrogate("results/neural_sim")`) or its folder; `joint_damping` kd, N m s/rad
    (0: the moments alone); `out_of_domain` one of `OUT_OF_DOMAIN`.

    A learned dynamics is checked when the environment is made, by the model itself: its body and
    ground must be `p` and `contact` (`trained_on`), and the action's command at the standing start
    must lie in its domain. The neural simulator never saw plain moments (kp = kd = 0: every
    training command was the walking controller's PD law), so it refuses ``joint_damping=0``,
    naming kd's domain; 2 N m s/rad lies in it. Give the same `joint_damping` to both dynamics to
    compare them.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, *, amplitude: float = 0.02, duration: float = 20.0, samples_per_step: int = 1,
                 max_moment: float = 150.0, forward_weight: float = 1.0, healthy_reward: float = 1.0,
                 ctrl_cost_weight: float = 1e-4, p: Params | None = None, contact: ContactParams | None = None,
                 limits: FallLimits | None = None, dynamics="physics", joint_damping: float = 0.0,
                 out_of_domain: str = "truncate", render_mode: str | None = None, _checked: bool = False):
        from bipedsym.control.walking import WalkGains
        from bipedsym.pipeline.dataset import DatasetSettings

        self._settings = DatasetSettings(amplitude=amplitude, duration=duration)  # checks both, naming them
        if isinstance(samples_per_step, bool) or not isinstance(samples_per_step, int | np.integer) \
                or not 1 <= samples_per_step <= 1000:
            raise ValueError(f"samples_per_step == {samples_per_step!r}, must be an integer from 1 to 1000")
        self.max_moment = Interval(gt=0, le=1e4).check("max_moment", max_moment, "N m")
        # the in-loop kd range of the walking controller's gains (WalkGains.kd_knee's rule): what the loop integrates
        self.joint_damping = WalkGains.declared("kd_knee")[0].check("joint_damping", joint_damping, "N m s/rad")
        if out_of_domain not in OUT_OF_DOMAIN:
            raise ValueError(f"out_of_domain == {out_of_domain!r}, must be one of {list(OUT_OF_DOMAIN)}")
        self.out_of_domain = out_of_domain
        weights = {"forward_weight": forward_weight, "healthy_reward": healthy_reward,
                   "ctrl_cost_weight": ctrl_cost_weight}
        for name, value in weights.items():
            weights[name] = Interval().check(name, value)
        self.forward_weight, self.healthy_reward, self.ctrl_cost_weight = weights.values()
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode == {render_mode!r}, must be None or one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.samples_per_step = int(samples_per_step)
        self.p, self.contact, self.limits = p or Params(), contact or ContactParams(), limits or FallLimits()
        self.action_space = spaces.Box(-self.max_moment, self.max_moment, shape=(4,), dtype=np.float64)
        low = np.full(len(OBSERVATION), -np.inf)
        high = np.full(len(OBSERVATION), np.inf)
        low[14:16], high[14:16] = 0.0, 1.0
        self.observation_space = spaces.Box(low, high, dtype=np.float64)
        self.sim: Simulator | None = None
        self.terrain: Terrain | None = None
        self.dynamics = _resolve_dynamics(dynamics)
        # (`_checked`: `WalkVectorEnv`'s copies, whose first environment checked these same settings)
        if not _checked and not (isinstance(self.dynamics, str) and self.dynamics == "physics"):
            self._check_learned()

    def _check_learned(self) -> None:
        """Refuse (ValueError) a learned dynamics that cannot run this environment, by its own checks:
        `Simulator` refuses another body or ground, and one sample from the standing start on level
        ground with the zero action finds the command outside the model's domain, if it is."""
        from bipedsym.control.walking import start_state

        flat = Terrain.flat()
        q0, qd0 = start_state(self.p, flat)
        sim = Simulator(self.p, flat, q0, qd0, contact=self.contact, limits=self.limits, dynamics=self.dynamics)
        sim.step(self._command(sim, np.zeros(4)))
        if sim.out_of_domain:
            hint = (" Plain moments are kp = kd = 0, which it never saw: give joint_damping (N m s/rad) within its "
                    "kd domain, e.g. joint_damping=2.0 (the walking controller's in-loop knee damping), and the "
                    "same to the physics to compare." if self.joint_damping == 0 else "")
            raise ValueError(f"dynamics: the learned model refuses this environment's action at the standing start: "
                             f"{sim.outcome.message}.{hint}")

    def _command(self, sim: Simulator, a: np.ndarray):
        """What `sim` holds over the step for the clipped action a (4,) N m: the moments themselves,
        or with `joint_damping` the PD law with kp = 0 (its targets, the current joint angles, matter
        only to a learned model, as its PD-error inputs)."""
        if self.joint_damping == 0:
            return a
        return JointCommand(sim.q[JOINTS].tolist(), 0.0, self.joint_damping, a.tolist(), self.max_moment)

    def _observation(self) -> np.ndarray:
        sim = self.sim
        assert sim is not None and self.terrain is not None
        q = sim.q
        return np.concatenate([q, sim.qd, sim.touching.astype(float), [self.terrain.height_at(float(q[0]))]])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        from bipedsym.control.walking import WalkGains, start_state
        from bipedsym.pipeline.dataset import make_terrain

        super().reset(seed=seed)
        options = options or {}
        unknown = sorted(set(options) - {"terrain_seed"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; allowed: ['terrain_seed']")
        terrain_seed = int(options.get("terrain_seed", self.np_random.integers(2**31 - 1)))
        settings = self._settings.replace(seed=terrain_seed)
        self.terrain = terrain = make_terrain(settings, WalkGains().speed)  # the walk it is built for
        q0, qd0 = start_state(self.p, terrain)
        self.sim = Simulator(self.p, terrain, q0, qd0, contact=self.contact, limits=self.limits,
                             dynamics=self.dynamics)
        return self._observation(), {"terrain_seed": terrain_seed, "t": 0.0}

    def step(self, action):
        a, before = self._act(action)
        sim = self.sim
        assert sim is not None  # (_act checked it)
        sim.step(self._command(sim, a), self.samples_per_step)
        return self._outcome(a, before)

    def _act(self, action) -> tuple[np.ndarray, tuple[float, float]]:
        """The checked, clipped action and (x0, t) before the step."""
        if self.sim is None:
            raise RuntimeError("WalkEnv.step before reset(): call env.reset() first")
        if self.sim.done:
            raise RuntimeError(f"WalkEnv.step after the episode ended ({self.sim.outcome}): call env.reset() first")
        a = np.asarray(action, dtype=float)
        if a.shape != (4,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 4 finite joint moments (N m), got {action!r}")
        return np.clip(a, -self.max_moment, self.max_moment), (float(self.sim.q[0]), self.sim.t)

    def _outcome(self, a: np.ndarray, before: tuple[float, float]):
        """(observation, reward, terminated, truncated, info) of the step taken with action a."""
        sim = self.sim
        assert sim is not None
        x_before, t_before = before
        elapsed = sim.t - t_before
        speed = (float(sim.q[0]) - x_before) / elapsed if elapsed > 0 else 0.0
        # a learned model's domain exit is its limit, not the task's end: truncated by default
        exited = sim.out_of_domain and self.out_of_domain == "truncate"
        terminated = sim.done and not exited
        reward = (self.forward_weight * speed + (0.0 if terminated else self.healthy_reward)
                  - self.ctrl_cost_weight * float(a @ a))
        truncated = not terminated and (exited or sim.t >= self._settings.duration - 0.5 * SAMPLE_DT)
        info = {"t": sim.t, "forward_speed": speed, "outcome": str(sim.outcome), "message": sim.outcome.message,
                "out_of_domain": sim.out_of_domain}
        return self._observation(), reward, terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("WalkEnv.render without a render_mode: make the environment with render_mode='rgb_array'")
            return None
        if self.sim is None or self.terrain is None:
            raise RuntimeError("WalkEnv.render before reset(): call env.reset() first")
        from bipedsym.pipeline.figures import animation_frames, plt

        fig, draw, _ = animation_frames(self.sim.q[None], self.terrain.points, self.p, clips=[("", 0, 1)], every=1,
                                        t=np.array([self.sim.t]))
        try:
            draw(0)
            fig.canvas.draw()
            return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        finally:
            plt.close(fig)


#: Most environments one `WalkVectorEnv` holds (each robot's rows take about 100 kB).
MAX_ENVS = 10_000


class WalkVectorEnv(gym.vector.VectorEnv):
    """`num_envs` `WalkEnv`s stepped side by side in one C call per step (`step_simulators`: OpenMP
    threads, `threads` at most), each the same bits as its `WalkEnv` alone. The keywords are
    `WalkEnv`'s. Observations (num_envs, 17), actions (num_envs, 4), rewards, terminations and
    truncations (num_envs,); infos {"t", "forward_speed", "out_of_domain"} arrays with their "_t"
    masks. On a learned dynamics (``dynamics=``, a model or its folder, loaded once and checked
    once for all) the model's step runs in the same C call, one work area per robot.

    Autoreset as Gymnasium's default (NEXT_STEP): the step after an episode ends resets that
    environment (a new terrain from its generator) and ignores its action. ``reset(seed=s)`` seeds
    environment i with s + i (a list gives each its own).
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 8, *, threads: int | None = None, **kwargs):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or not 1 <= num_envs <= MAX_ENVS:
            raise ValueError(f"num_envs == {num_envs!r}, must be an integer from 1 to {MAX_ENVS}")
        if "dynamics" in kwargs:  # a folder loaded once: every robot steps the one model
            kwargs["dynamics"] = _resolve_dynamics(kwargs["dynamics"])
        first = WalkEnv(**kwargs)  # checks a learned dynamics against these settings, once for all
        self.envs = [first, *(WalkEnv(**kwargs, _checked=True) for _ in range(int(num_envs) - 1))]
        self.num_envs, self.threads = int(num_envs), threads
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._ended = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seeds: list = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        elif isinstance(seed, list | tuple | np.ndarray) and len(seed) == self.num_envs:
            seeds = [int(s) for s in seed]
        else:
            raise ValueError(f"reset: seed == {seed!r}, must be None, an integer or {self.num_envs} integers")
        results = [env.reset(seed=s, options=options) for env, s in zip(self.envs, seeds, strict=True)]
        self._ended[:] = False
        return np.stack([obs for obs, _ in results]), self._infos([info for _, info in results])

    def step(self, actions):
        from bipedsym.sim.run import step_simulators

        actions = np.asarray(actions, dtype=float)
        if actions.shape != (self.num_envs, 4):
            raise ValueError(f"actions must have shape ({self.num_envs}, 4), got {actions.shape}")
        out: list[Any] = [None] * self.num_envs
        stepping = [i for i in range(self.num_envs) if not self._ended[i]]
        acted = [self.envs[i]._act(actions[i]) for i in stepping]  # every action checked before anything changes
        for i in np.flatnonzero(self._ended):  # NEXT_STEP autoreset: this step resets it, its action is ignored
            obs, info = self.envs[i].reset()
            out[i] = (obs, 0.0, False, False, info)
        sims = [self.envs[i].sim for i in stepping]  # (_act checked them)
        commands = [self.envs[i]._command(sim, a) for i, sim, (a, _) in zip(stepping, sims, acted, strict=True)]
        step_simulators(sims, commands, self.envs[0].samples_per_step, self.threads)
        for i, (a, before) in zip(stepping, acted, strict=True):
            out[i] = self.envs[i]._outcome(a, before)
        obs, rewards, terminated, truncated, infos = zip(*out, strict=True)
        self._ended = np.logical_or(terminated, truncated)
        return (np.stack(obs), np.array(rewards, dtype=float), np.array(terminated, dtype=bool),
                np.array(truncated, dtype=bool), self._infos(infos))

    def _infos(self, infos) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for key in ("t", "forward_speed", "terrain_seed", "out_of_domain"):
            have = np.array([key in info for info in infos])
            if have.any():
                out[key] = np.array([info.get(key, 0) for info in infos],
                                    dtype=bool if key == "out_of_domain" else None)
                out[f"_{key}"] = have
        return out


gym.register(id="bipedsym/Walk-v0", entry_point="bipedsym.envs:WalkEnv",
             vector_entry_point="bipedsym.envs:WalkVectorEnv")
