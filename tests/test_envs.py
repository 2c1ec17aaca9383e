"""The Gymnasium environment bipedsym/Walk-v0 (`bipedsym.envs`, the gym extra)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import bipedsym.envs  # noqa: E402  (registers bipedsym/Walk-v0)
from bipedsym import ContactParams, FallLimits, JointCommand, Params, simulate  # noqa: E402
from bipedsym.control.walking import start_state  # noqa: E402
from bipedsym.pipeline import dataset  # noqa: E402

NEURAL_SIM = Path(__file__).resolve().parents[1] / "results" / "neural_sim"  # what `make neural` committed


def test_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("bipedsym/Walk-v0", duration=1.0, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)


def test_an_episode_is_simulate_with_the_same_moments_and_ends_at_a_fall():
    env = bipedsym.envs.WalkEnv(amplitude=0.02, duration=5.0)
    obs, info = env.reset(options={"terrain_seed": 7})
    actions = np.random.default_rng(0).normal(0.0, 20.0, size=(1000, 4))
    rows, rewards = [obs], []
    for a in actions:
        obs, reward, terminated, truncated, step_info = env.step(a)
        rows.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and not truncated and step_info["outcome"] == "fell" and not step_info["out_of_domain"]
    p = Params()
    terrain = dataset.make_terrain(dataset.DatasetSettings(seed=7, amplitude=0.02, duration=5.0), 0.9)
    q0, qd0 = start_state(p, terrain)
    traj = simulate(p, terrain, lambda t, q, qd: actions[round(t / 0.005)], q0, qd0, 5.0)
    obs = np.array(rows)
    np.testing.assert_array_equal(obs[1:, :7], traj.q)
    np.testing.assert_array_equal(obs[1:, 7:14], traj.qd)
    np.testing.assert_array_equal(obs[1:, 14:16], traj.contact)
    # without joint damping the action is the applied moment (simulate's mean over each sample), so
    # the control cost on the action is the cost on the moments
    np.testing.assert_allclose(traj.M, actions[:len(traj.M)], rtol=1e-12, atol=0)
    # the reward: forward speed + alive bonus (not on the falling step) - the moments' cost
    speed = np.diff(obs[:, 0]) / 0.005
    alive = np.r_[np.ones(len(rewards) - 1), 0.0]
    np.testing.assert_allclose(rewards, speed + alive - 1e-4 * np.sum(actions[:len(rewards)] ** 2, axis=1),
                               rtol=1e-9, atol=1e-9)
    with pytest.raises(RuntimeError, match="episode ended"):
        env.step(np.zeros(4))


def test_the_seed_draws_the_terrain_and_truncation_comes_at_the_duration():
    env = bipedsym.envs.WalkEnv(duration=0.1, samples_per_step=5)
    _, a = env.reset(seed=3)
    _, b = env.reset(seed=3)
    _, c = env.reset(seed=4)
    assert a["terrain_seed"] == b["terrain_seed"] != c["terrain_seed"]
    steps = 0
    while True:
        _, _, terminated, truncated, info = env.step(np.zeros(4))
        steps += 1
        if terminated or truncated:
            break
    assert truncated and steps == 4 and info["t"] == pytest.approx(0.1)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"amplitude": -0.01}, "amplitude"),
    ({"samples_per_step": 0}, "samples_per_step == 0"),
    ({"max_moment": np.inf}, "max_moment"),
    ({"render_mode": "human"}, "render_mode == 'human'"),
    ({"out_of_domain": "bootstrap"}, r"out_of_domain == 'bootstrap', must be one of \['truncate', 'terminate'\]"),
])
def test_bad_settings_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        bipedsym.envs.WalkEnv(**kwargs)


def test_bad_actions_and_order_are_refused():
    env = bipedsym.envs.WalkEnv()
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(4))
    env.reset(seed=0)
    for bad in ([1.0, 2.0], [np.nan, 0, 0, 0]):
        with pytest.raises(ValueError, match="4 finite joint moments"):
            env.step(bad)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"terrain": 1})


def test_the_vector_env_is_its_envs_side_by_side_with_next_step_autoreset():
    vec = gym.make_vec("bipedsym/Walk-v0", num_envs=3, vectorization_mode="vector_entry_point", duration=0.3)
    singles = [bipedsym.envs.WalkEnv(duration=0.3) for _ in range(3)]
    obs, infos = vec.reset(seed=10)
    for i, env in enumerate(singles):
        single_obs, info = env.reset(seed=10 + i)
        np.testing.assert_array_equal(obs[i], single_obs)
        assert infos["terrain_seed"][i] == info["terrain_seed"]
    actions = np.random.default_rng(2).normal(0.0, 40.0, size=(150, 3, 4))
    ended = [False] * 3
    resets = [0, 0, 0]
    for k in range(150):
        obs, rewards, terminated, truncated, _ = vec.step(actions[k])
        for i, env in enumerate(singles):
            if ended[i]:
                expected = (env.reset()[0], 0.0, False, False)
                resets[i] += 1
            else:
                expected = env.step(actions[k, i])[:4]
            np.testing.assert_array_equal(obs[i], expected[0])
            assert (rewards[i], terminated[i], truncated[i]) == tuple(expected[1:])
            ended[i] = bool(terminated[i] or truncated[i])
    assert min(resets) >= 1  # every environment ended (a fall or the 0.3 s) and was reset at least once
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 4\)"):
        vec.step(np.zeros((2, 4)))
    # a bad action anywhere changes nothing: no environment is reset or stepped
    before = [(env.sim.t, env.sim.q.copy()) for env in vec.unwrapped.envs]
    bad = np.zeros((3, 4))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="4 finite joint moments"):
        vec.step(bad)
    envs = vec.unwrapped.envs
    assert all(env.sim.t == t and np.array_equal(env.sim.q, q) for env, (t, q) in zip(envs, before, strict=True))


def test_actions_beyond_the_limit_are_clipped_and_the_reward_spans_the_step():
    a, b = bipedsym.envs.WalkEnv(samples_per_step=4), bipedsym.envs.WalkEnv(samples_per_step=4)
    start, _ = a.reset(seed=1)
    b.reset(seed=1)
    obs_a, reward_a, terminated, *_ = a.step([1e4, -1e4, 0.0, 0.0])
    obs_b, reward_b, *_ = b.step([150.0, -150.0, 0.0, 0.0])  # the limit, max_moment
    np.testing.assert_array_equal(obs_a, obs_b)
    assert not terminated and reward_a == reward_b and b.sim.t == pytest.approx(0.02)
    expected = (obs_b[0] - start[0]) / 0.02 + 1.0 - 1e-4 * 2 * 150.0**2  # speed over the 4 samples + alive - cost
    assert reward_b == pytest.approx(expected, rel=1e-12)



# ---- on the learned dynamics (results/neural_sim) ----


@pytest.fixture(scope="module")
def model():
    if not (NEURAL_SIM / "neural_sim.json").is_file():
        pytest.skip(f"no committed neural simulator at {NEURAL_SIM} (`make neural` writes it)")
    return bipedsym.load_surrogate(NEURAL_SIM)


def test_env_on_the_learned_dynamics_passes_gymnasiums_checker(model):
    from gymnasium.utils.env_checker import check_env

    env = gym.make("bipedsym/Walk-v0", duration=1.0, render_mode="rgb_array", dynamics=str(NEURAL_SIM),
                   joint_damping=2.0)
    assert env.unwrapped.dynamics.describe() == model.describe()  # the folder, loaded
    check_env(env.unwrapped, skip_render_check=False)


@pytest.mark.parametrize("out_of_domain", ["truncate", "terminate"])
def test_a_learned_episode_is_simulate_with_the_model_and_ends_at_its_domain(model, out_of_domain):
    """With falls not counted, random moments take the robot where no training state was: the step
    that would leave the domain is not taken, and ends the episode as "diverged", naming the input:
    truncated by default (the model's limit, not the task's end: the alive bonus kept), terminated
    when asked."""
    no_falls = FallLimits(min_height=-np.inf, max_tilt=np.inf)
    env = bipedsym.envs.WalkEnv(duration=5.0, dynamics=model, joint_damping=2.0, limits=no_falls,
                                out_of_domain=out_of_domain)
    obs, _ = env.reset(options={"terrain_seed": 7})
    actions = np.random.default_rng(0).normal(0.0, 20.0, size=(1000, 4))
    rows, rewards = [obs], []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        rows.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    truncating = out_of_domain == "truncate"
    assert (truncated, terminated) == (truncating, not truncating)
    assert info["outcome"] == "diverged" and info["out_of_domain"]
    assert info["t"] < 1.0  # (the docs say so: a policy's exploration soon leaves what the model learned)
    assert "outside its domain" in info["message"] and info["forward_speed"] == 0.0  # no sample taken
    p = Params()
    terrain = dataset.make_terrain(dataset.DatasetSettings(seed=7, amplitude=0.02, duration=5.0), 0.9)
    q0, qd0 = start_state(p, terrain)

    def damped(t, q, qd):  # the environment's command: the moment, joint damping 2 N m s/rad, no stiffness
        return JointCommand(q[3:].tolist(), 0.0, 2.0, actions[round(t / 0.005)].tolist(), 150.0)

    traj = simulate(p, terrain, damped, q0, qd0, 5.0, limits=no_falls, dynamics=model)
    assert traj.outcome == "diverged" and traj.outcome.message == info["message"]
    obs = np.array(rows)
    np.testing.assert_array_equal(obs[1:-1, :7], traj.q)  # the refused step leaves the state as it was
    np.testing.assert_array_equal(obs[1:-1, 7:14], traj.qd)
    np.testing.assert_array_equal(obs[1:-1, 14:16], traj.contact)
    np.testing.assert_array_equal(obs[-1], obs[-2])
    # the reward as on the physics: speed + alive (not on a terminated step) - the moments' cost (the
    # action's: the damping's part of the applied moment is passive, not charged)
    speed = np.r_[np.diff(obs[:-1, 0]) / 0.005, 0.0]
    alive = np.r_[np.ones(len(rewards) - 1), float(truncating)]
    np.testing.assert_allclose(rewards, speed + alive - 1e-4 * np.sum(actions[:len(rewards)] ** 2, axis=1),
                               rtol=1e-9, atol=1e-9)


def test_joint_damping_on_the_physics_is_simulate_with_the_same_command():
    env = bipedsym.envs.WalkEnv(duration=0.5, joint_damping=2.0)
    start, _ = env.reset(options={"terrain_seed": 3})
    actions = np.random.default_rng(1).normal(0.0, 300.0, size=(100, 4))  # beyond max_moment: clipped
    rows, rewards = [], []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        rows.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    p = Params()
    terrain = dataset.make_terrain(dataset.DatasetSettings(seed=3, amplitude=0.02, duration=0.5), 0.9)
    q0, qd0 = start_state(p, terrain)
    clipped = np.clip(actions, -150.0, 150.0)
    traj = simulate(p, terrain, lambda t, q, qd: JointCommand(0.0, 0.0, 2.0, clipped[round(t / 0.005)], 150.0),
                    q0, qd0, 0.5)  # (the targets do nothing without stiffness, on the physics)
    assert len(traj.q) == len(rows) > 20
    np.testing.assert_array_equal(np.array(rows)[:, :14], np.c_[traj.q, traj.qd])
    # the control cost is on the clipped action, not on the applied moment a - kd q' (which differs)
    n = len(rewards)
    assert np.max(np.abs(traj.M - clipped[:n])) > 1.0
    speed = np.diff(np.r_[start[0], traj.q[:, 0]]) / 0.005
    alive = np.r_[np.ones(n - 1), 0.0 if terminated else 1.0]
    np.testing.assert_allclose(rewards, speed + alive - 1e-4 * np.sum(clipped[:n] ** 2, axis=1), rtol=1e-9,
                               atol=1e-9)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({}, r"kd_beta_L == 0 lies outside its domain .* give joint_damping"),  # plain moments: never seen
    ({"joint_damping": 2.0, "p": Params(m0=35.0)}, r"trained on other params \(m0 30.0\); this run has m0 35.0"),
    ({"joint_damping": 2.0, "contact": ContactParams(mu_s=1.0)}, r"trained on other contact \(mu_s 0.9\)"),
    ({"joint_damping": 200.0}, "joint_damping"),
])
def test_the_learned_dynamics_refuses_what_it_did_not_learn_when_made(model, kwargs, message):
    with pytest.raises(ValueError, match=message):
        bipedsym.envs.WalkEnv(dynamics=model, **kwargs)


def test_a_folder_without_a_neural_simulator_is_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match="no neural simulator there"):
        gym.make("bipedsym/Walk-v0", dynamics=str(tmp_path))
    with pytest.raises(ValueError, match="must be 'physics' or a learned model"):
        bipedsym.envs.WalkEnv(dynamics=object())


def test_the_learned_vector_env_is_its_envs_side_by_side_in_one_c_call_per_step(model, monkeypatch):
    from bipedsym.sim.compiled import LoopBatch

    kwargs = {"duration": 0.3, "dynamics": model, "joint_damping": 2.0}
    vec = gym.make_vec("bipedsym/Walk-v0", num_envs=3, vectorization_mode="vector_entry_point",
                       **{**kwargs, "dynamics": str(NEURAL_SIM)})
    singles = [bipedsym.envs.WalkEnv(**kwargs) for _ in range(3)]
    obs, _ = vec.reset(seed=20)
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(obs[i], env.reset(seed=20 + i)[0])
    calls = []
    run = LoopBatch.run
    monkeypatch.setattr(LoopBatch, "run", lambda self, *a, **k: calls.append(1) or run(self, *a, **k))
    actions = np.random.default_rng(3).normal(0.0, 60.0, size=(120, 3, 4))
    ended, resets, exits, stepped = [False] * 3, [0, 0, 0], 0, 0
    for k in range(120):
        stepped += not all(ended)  # a step where every robot resets steps none
        obs, rewards, terminated, truncated, infos = vec.step(actions[k])
        for i, env in enumerate(singles):
            if ended[i]:
                expected = (env.reset()[0], 0.0, False, False)
                resets[i] += 1
            else:
                *expected, info = env.step(actions[k, i])
                assert infos["out_of_domain"][i] == info["out_of_domain"]
                exits += info["out_of_domain"]
            np.testing.assert_array_equal(obs[i], expected[0])
            assert (rewards[i], terminated[i], truncated[i]) == tuple(expected[1:])
            ended[i] = bool(terminated[i] or truncated[i])
    assert len(calls) == stepped > 100  # one C call per step: all the robots' learned steps in it
    assert vec.unwrapped.envs[0].dynamics is vec.unwrapped.envs[2].dynamics  # the folder loaded once
    assert min(resets) >= 1 and exits >= 1  # episodes ended (the 0.3 s, a fall, the model's domain), reset


def test_the_learned_vector_env_checks_the_model_once(model, monkeypatch):
    """The copies of a vector environment share their settings: the learned model is checked (a
    Simulator built and stepped) by the first only; a refused one is refused by it, naming why."""
    calls = []
    check = bipedsym.envs.WalkEnv._check_learned
    monkeypatch.setattr(bipedsym.envs.WalkEnv, "_check_learned", lambda self: calls.append(1) or check(self))
    vec = bipedsym.envs.WalkVectorEnv(4, duration=0.3, dynamics=model, joint_damping=2.0)
    assert len(calls) == 1 and len(vec.envs) == 4
    with pytest.raises(ValueError, match="give joint_damping"):
        bipedsym.envs.WalkVectorEnv(4, duration=0.3, dynamics=model)
    assert len(calls) == 2
