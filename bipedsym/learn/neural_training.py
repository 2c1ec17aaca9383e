"""Training the neural simulator (`bipedsym.learn.neural_sim`) for the closed loop (needs torch).

`train_neural_simulator(settings)`:

1. physics walks on several training terrains (`NeuralSettings.train_seeds`, the data set's ground
   with its roughness drawn from `amplitudes`), from perturbed standing starts, at drawn target
   speeds, most with the walking controller's commands perturbed
   (`bipedsym.learn.neural_data.PerturbedController`); falls kept;
2. many short runs from perturbed standing starts (`startup_runs`): the drop onto the ground and the
   first impacts, a sliver of a long walk, are what every closed-loop walk has to get through first;
3. rows of the walks repeated from perturbed states, relabelled by the physics (`noise_rows`): the
   states just off the walks' own, where a model's own errors take it;
4. a perceptron fitted one sample ahead (Adam, a one-cycle learning-rate schedule, mean squared
   error of the normalised outputs);
5. `rounds` of data aggregation: the model runs the controller in closed loop (the compiled loop,
   `simulate_batch(..., dynamics=model)`) from standing starts on the training terrains; every
   state it visits is relabelled by one physics sample (`bipedsym.learn.neural_data.physics_labels`)
   and added to the data, and the network is fitted again on all of it.

Each round's model walks the validation seeds (neither training nor judgement seeds) in closed loop
from the data set's standing start; the model that walks longest in all is kept (a later one on a
tie): fits differ from round to round, and a model is judged by what it does in the loop.

Every draw comes from `settings.seed`: the same settings give the same data and (on one machine,
with torch's deterministic CPU kernels) the same network.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from bipedsym import __version__
from bipedsym.control.walking import WalkGains, WalkingController, start_state
from bipedsym.learn import neural_data
from bipedsym.learn.neural_sim import N_IN, N_OUT, Y_DQ, Y_DQD, Y_F, Network, NeuralSimulator, NeuralStep, targets
from bipedsym.model.params import Params
from bipedsym.pipeline.dataset import DatasetSettings, WalkSetup
from bipedsym.pipeline.neural_settings import NeuralSettings
from bipedsym.sim.ground import ContactParams
from bipedsym.sim.run import SAMPLE_DT, simulate_batch
from bipedsym.sim.vector_field import N_Q


def _torch_model(network: Network) -> torch.nn.Sequential:
    """`network`'s layers as a torch perceptron (float32, ReLU between layers), its weights copied."""
    layers: list[torch.nn.Module] = []
    for i, (Wl, bl) in enumerate(network.weights):
        lin = torch.nn.Linear(*Wl.shape)
        with torch.no_grad():
            lin.weight.copy_(torch.tensor(Wl.T))
            lin.bias.copy_(torch.tensor(bl))
        layers += [lin] + ([torch.nn.ReLU()] if i + 1 < len(network.weights) else [])
    return torch.nn.Sequential(*layers)


def _weights(model: torch.nn.Sequential) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """The torch perceptron's layers as `Network.weights` (float64 W (n_in, n_out), b (n_out,))."""
    linear = [m for m in model if isinstance(m, torch.nn.Linear)]
    return tuple((m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy().copy())
                 for m in linear)


def fit_network(Z: np.ndarray, Y: np.ndarray, s: NeuralSettings, generator: torch.Generator,
                log: Callable[[str], None], *, start: Network | None = None) -> Network:
    """A perceptron fitted to Y (n, N_OUT) from Z (n, N_IN) (`NeuralSettings`: width, depth,
    epochs, batch, learning_rate); normalisation from the rows' mean and standard deviation.
    `start`: a trained network to go on from (fine-tuning, `bipedsym.pipeline.neural_finetune`): its
    weights the first ones, its normalisation kept (so that its weights keep their meaning; width and
    depth are its own), its domain widened to take in the rows' (`Network.domain`)."""
    if start is None:
        z_mean, z_scale = Z.mean(0), Z.std(0)
        z_scale[z_scale < 1e-9] = 1.0  # an input constant in the data (kd) passes as it is
        y_mean, y_scale = Y.mean(0), Y.std(0)
        y_scale[y_scale < 1e-12] = 1.0
    else:
        z_mean, z_scale, y_mean, y_scale = start.z_mean, start.z_scale, start.y_mean, start.y_scale
    Zt = torch.tensor((Z - z_mean) / z_scale, dtype=torch.float32)
    Yt = torch.tensor((Y - y_mean) / y_scale, dtype=torch.float32)
    if start is None:
        sizes = [N_IN, *([s.width] * s.depth), N_OUT]
        layers: list[torch.nn.Module] = []
        with torch.random.fork_rng():  # the layers' initial weights from `generator`, the global state untouched
            torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
            for a, b in zip(sizes[:-1], sizes[1:], strict=True):
                layers += [torch.nn.Linear(a, b), torch.nn.ReLU()]
        model = torch.nn.Sequential(*layers[:-1])
    else:
        model = _torch_model(start)
    n = len(Zt)
    per_epoch = max(1, n // s.batch)
    opt = torch.optim.Adam(model.parameters(), lr=s.learning_rate)
    schedule = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=s.learning_rate, total_steps=s.epochs * per_epoch)
    t0 = time.perf_counter()
    for epoch in range(s.epochs):
        order = torch.randperm(n, generator=generator)
        total = 0.0
        for i in range(per_epoch):
            idx = order[i * s.batch : (i + 1) * s.batch]
            loss = ((model(Zt[idx]) - Yt[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            schedule.step()
            total += float(loss.detach())
        if epoch == s.epochs - 1 or epoch % 5 == 0:
            log(f"  epoch {epoch + 1}/{s.epochs}: loss {total / per_epoch:.4g} ({time.perf_counter() - t0:.0f} s)")
    z_low, z_high = Network.domain(Z)
    if start is not None:  # the rows' range and the start's: what it learned before still lies inside
        z_low, z_high = np.minimum(z_low, start.z_low), np.maximum(z_high, start.z_high)
    return Network(_weights(model), z_mean, z_scale, y_mean, y_scale, z_low, z_high)


class _ThroughInputs(torch.autograd.Function):
    """The inputs z of states x, computed by the compiled code, with the gradient through them: z and
    dz/dx (`NeuralStep.inputs_jacobian`) come in from C, and the backward pass is J^T g."""

    @staticmethod
    def forward(ctx, x, z, J):  # noqa: D102 - torch's interface
        ctx.save_for_backward(J)
        return z

    @staticmethod
    def backward(ctx, g):  # noqa: D102
        (J,) = ctx.saved_tensors
        return torch.einsum("nij,ni->nj", J, g), None, None


def _rollout_fit(network: Network, walks: list[dict[str, np.ndarray]], s: NeuralSettings, probe: NeuralStep,
                 p: Params, cp: ContactParams, generator: torch.Generator, log: Callable[[str], None]) -> Network:
    """`network` trained further on a multi-step loss: from starts every half horizon along the physics
    walks, the model rolls `rollout_horizon` samples forward on its own state (the recorded commands,
    contact states and windows held: the discrete parts teacher-forced), and the loss is the mean
    squared error of every predicted state and force, each normalised by its one-sample spread, the
    gradient flowing through the inputs of the model's own states (`_ThroughInputs`)."""
    H = s.rollout_horizon
    starts = [(w, k) for w in walks for k in range(0, len(w["x"]) - H, max(1, H // 2))]
    X = np.stack([np.concatenate([w["x"][k : k + H], w["x_next"][k + H - 1 : k + H]]) for w, k in starts])
    C, U, W, F = (np.stack([w[name][k : k + H] for w, k in starts]) for name in ("contact", "command", "windows", "F"))
    model = _torch_model(network)
    zm, zs, ym, ys = (torch.tensor(getattr(network, n)) for n in ("z_mean", "z_scale", "y_mean", "y_scale"))
    x_scale = torch.tensor(np.concatenate([network.y_scale[Y_DQ], network.y_scale[Y_DQD]]))
    opt = torch.optim.Adam(model.parameters(), lr=s.rollout_learning_rate)
    pv, cpv = p.as_array(), cp.as_array()
    n, batch = len(starts), min(s.batch, len(starts))
    t0 = time.perf_counter()
    for epoch in range(s.rollout_epochs):
        order = torch.randperm(n, generator=generator).numpy()
        total = 0.0
        for b in range(max(1, n // batch)):
            idx = order[b * batch : (b + 1) * batch]
            x = torch.tensor(X[idx, 0])
            loss = torch.zeros((), dtype=torch.float64)
            for h in range(H):
                args = (C[idx, h], U[idx, h], W[idx, h], pv, cpv)
                xn = x.detach().numpy()
                z = _ThroughInputs.apply(x, torch.tensor(probe.inputs(xn, *args)),
                                         torch.tensor(probe.inputs_jacobian(xn, *args)))
                y = model(((z - zm) / zs).float()).double() * ys + ym
                x = torch.cat([x[:, :N_Q] + SAMPLE_DT * x[:, N_Q:] + y[:, Y_DQ], x[:, N_Q:] + y[:, Y_DQD]], dim=1)
                loss = loss + (((x - torch.tensor(X[idx, h + 1])) / x_scale) ** 2).mean() \
                    + (((y[:, Y_F] - torch.tensor(F[idx, h])) / ys[Y_F]) ** 2).mean()
            opt.zero_grad()
            (loss / H).backward()
            opt.step()
            total += float(loss.detach()) / H
        log(f"  rollout epoch {epoch + 1}/{s.rollout_epochs}: loss {total / max(1, n // batch):.4g} "
            f"({time.perf_counter() - t0:.0f} s, {n} starts, horizon {H})")
    return Network(_weights(model), network.z_mean, network.z_scale, network.y_mean, network.y_scale, network.z_low,
                   network.z_high)


def _starts(s: NeuralSettings, rng: np.random.Generator, n: int, p: Params, cp: ContactParams):
    """n (terrain, gains, q0, qd0) of training walks: the data set's ground (`WalkSetup`) of the
    training seeds in turn, drawn roughness and target speed, a perturbed standing start (every
    fourth the data set's own)."""
    out = []
    for i in range(n):
        settings = DatasetSettings(seed=int(s.train_seeds[i % len(s.train_seeds)]),
                                   amplitude=float(rng.choice(s.amplitudes)),
                                   duration=max(s.duration, s.visit_duration))
        gains = WalkGains(speed=float(rng.uniform(s.speed_min, s.speed_max)))
        setup = WalkSetup(settings, p, cp, gains)
        q0, qd0 = setup.q0, setup.qd0
        if i % 4:
            q0, qd0 = start_state(p, setup.terrain, lead=float(rng.uniform(0.02, 0.06)),
                                  alpha=float(rng.uniform(0.03, 0.07)), back=float(rng.uniform(0.3, 0.4)))
            qd0 = qd0 + 0.02 * rng.standard_normal(N_Q)
        out.append((setup.terrain, gains, q0, qd0))
    return out


def _walks(s: NeuralSettings, rng: np.random.Generator, starts, p: Params, cp: ContactParams, dynamics,
           duration: float) -> list[dict[str, np.ndarray]]:
    """The rows of one batch of walks from `starts` (`_starts`) under `dynamics`."""
    controllers: list[Callable] = []
    for terrain, gains, _, _ in starts:
        c: Callable = WalkingController(p, terrain, gains)
        if rng.uniform() < s.perturbed_share:
            c = neural_data.PerturbedController(c, np.random.default_rng(rng.integers(2**63)), SAMPLE_DT,
                                                target_sd=s.target_sd, feedforward_sd=s.feedforward_sd,
                                                gain_sd=s.gain_sd)
        controllers.append(c)
    runs = simulate_batch(p, [t for t, *_ in starts], controllers, np.array([q for *_, q, _ in starts]),
                          np.array([v for *_, v in starts]), duration, contact=cp, dynamics=dynamics)
    return [neural_data.walk_rows(tr, t, p, cp) for tr, (t, *_) in zip(runs, starts, strict=True) if len(tr.t)]


def train_neural_simulator(settings: NeuralSettings | None = None, *, p: Params | None = None,
                           cp: ContactParams | None = None, log: Callable[[str], None] = print
                           ) -> tuple[NeuralSimulator, dict]:
    """The neural simulator trained as the module docstring says, and a record of the training
    (rows per round, the closed-loop visits' lengths, times), JSON-ready."""
    s = settings or NeuralSettings()
    p, cp = p or Params(), cp or ContactParams()
    rng = np.random.default_rng(s.seed)
    generator = torch.Generator().manual_seed(s.seed)
    probe = NeuralStep(Network(((np.zeros((N_IN, 1)), np.zeros(1)), (np.zeros((1, N_OUT)), np.zeros(N_OUT))),
                               np.zeros(N_IN), np.ones(N_IN), np.zeros(N_OUT), np.ones(N_OUT)), SAMPLE_DT)

    def features(rows):
        return probe.inputs(rows["x"], rows["contact"], rows["command"], rows["windows"], p.as_array(), cp.as_array())

    t0 = time.perf_counter()
    walks = _walks(s, rng, _starts(s, rng, len(s.train_seeds), p, cp), p, cp, "physics", s.duration)
    rows = neural_data.concatenated(walks)
    parts = [rows]
    if s.startup_runs:
        parts.append(neural_data.concatenated(_walks(s, rng, _starts(s, rng, s.startup_runs, p, cp), p, cp,
                                                     "physics", s.startup_duration)))
    if s.noise_rows:
        parts.append(neural_data.physics_labels(neural_data.perturbed_states(rows, s.noise_rows, s.noise_scale, rng),
                                                p, cp))
    Zs, Ys = [features(part) for part in parts], [targets(part, SAMPLE_DT) for part in parts]
    record: dict[str, Any] = {"physics_rows": [len(part["x"]) for part in parts], "rounds": []}
    log(f"neural: {' + '.join(str(len(part['x'])) for part in parts)} physics rows (walks, start-ups, perturbed "
        f"states; {time.perf_counter() - t0:.0f} s)")
    network = fit_network(np.concatenate(Zs), np.concatenate(Ys), s, generator, log)
    meta = {"version": __version__, "settings": s.as_dict(), "params": p.as_dict(), "contact": cp.as_dict()}
    model = NeuralSimulator(network, SAMPLE_DT, meta)
    score, harder = _validation(model, s, p, cp), _validation(model, s, p, cp, s.validation_tiebreak)
    # the fit kept: the most validation samples, then (a tie: fits that walk every seed) the most at the tie-break
    best: tuple[tuple[int, int], int | str, NeuralSimulator] = ((sum(score), sum(harder)), 0, model)
    record["validation"] = [score]
    if s.validation_tiebreak:
        record["validation_tiebreak"] = [harder]
    most = len(score) * round(s.validation_duration / SAMPLE_DT)
    log(f"neural: fit 0 walks {sum(score)} validation samples of {most}" + _harder(s, harder))
    for r in range(s.rounds):
        t1 = time.perf_counter()
        visits = _walks(s, rng, _starts(s, rng, s.visit_robots, p, cp), p, cp, model, s.visit_duration)
        lengths = [len(v["x"]) for v in visits]
        labelled = neural_data.physics_labels(neural_data.concatenated(visits), p, cp)
        Zs.append(features(labelled))
        Ys.append(targets(labelled, SAMPLE_DT))
        log(f"neural: round {r + 1}/{s.rounds}: {len(labelled['x'])} visited rows relabelled (closed-loop runs "
            f"{min(lengths)}-{max(lengths)} samples, median {int(np.median(lengths))})")
        network = fit_network(np.concatenate(Zs), np.concatenate(Ys), s, generator, log)
        model = NeuralSimulator(network, SAMPLE_DT, meta)
        score, harder = _validation(model, s, p, cp), _validation(model, s, p, cp, s.validation_tiebreak)
        record["validation"].append(score)
        if s.validation_tiebreak:
            record["validation_tiebreak"].append(harder)
        log(f"neural: fit {r + 1} walks {sum(score)} validation samples of {most}" + _harder(s, harder))
        if (sum(score), sum(harder)) >= best[0]:
            best = ((sum(score), sum(harder)), r + 1, model)
        record["rounds"].append({"visited_rows": len(labelled["x"]), "run_lengths": lengths,
                                 "seconds": round(time.perf_counter() - t1, 1)})
    if s.rollout_epochs:
        t1 = time.perf_counter()
        tuned = NeuralSimulator(_rollout_fit(best[2].network, walks, s, probe, p, cp, generator, log), SAMPLE_DT,
                                meta)
        score, harder = _validation(tuned, s, p, cp), _validation(tuned, s, p, cp, s.validation_tiebreak)
        record["validation"].append(score)
        if s.validation_tiebreak:
            record["validation_tiebreak"].append(harder)
        record["rollout_fit"] = {"validation": sum(score), "seconds": round(time.perf_counter() - t1, 1)}
        log(f"neural: the multi-step fit walks {sum(score)} validation samples of {most}" + _harder(s, harder))
        if (sum(score), sum(harder)) >= best[0]:
            best = ((sum(score), sum(harder)), "rollout", tuned)
    model = best[2]
    record["kept_fit"] = best[1]
    record["rows"] = int(sum(len(z) for z in Zs))
    record["seconds"] = round(time.perf_counter() - t0, 1)
    model.meta["training"] = {k: v for k, v in record.items()
                              if k not in ("rounds", "validation", "validation_tiebreak")}
    return model, record


def _harder(s: NeuralSettings, harder: list[int]) -> str:
    return f", {sum(harder)} at {s.validation_tiebreak:g} m" if s.validation_tiebreak else ""


def _validation(model: NeuralSimulator, s: NeuralSettings, p: Params, cp: ContactParams,
                amplitude: float | None = None) -> list[int]:
    """Samples walked in closed loop on each validation seed, from the data set's standing start, on
    ground of final roughness `amplitude` (m; None: the judgement's `eval_amplitude`; 0: no walks, [])."""
    if not s.validation_seeds or amplitude == 0:
        return []
    setups = [WalkSetup(DatasetSettings(seed=int(seed), amplitude=s.eval_amplitude if amplitude is None else amplitude,
                                        duration=s.validation_duration), p, cp) for seed in s.validation_seeds]
    runs = simulate_batch(p, [w.terrain for w in setups], [w.controller for w in setups],
                          np.array([w.q0 for w in setups]), np.array([w.qd0 for w in setups]),
                          s.validation_duration, contact=cp, dynamics=model)
    return [len(tr.t) for tr in runs]
