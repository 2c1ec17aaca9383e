"""Gait optimisation: one periodic walking step of the 7-DOF floating-base biped, with IPOPT.

Built on the CasADi functions in generated/ (`mass_matrix`, `rhs`, `foot_positions`), not on a
second derivation. The problem, over one step of duration T on a grid of N intervals:

* decision variables at every node k: q_k, q'_k, q''_k (7 each), moments M_k (4), stance-tip force
  F_k (2); plus the post-impact velocity and the impact impulse;
* dynamics in implicit form at every node, A(q_k) q''_k = b(q_k, q'_k, M_k, F_k) (no inverse of A);
  backward-Euler collocation q_{k+1} = q_k + h q'_{k+1}, q'_{k+1} = q'_k + h q''_{k+1} (default) or
  trapezoidal;
* contact: **a stance constraint with a heel-strike impact map** rather than the compliant ground.
  The left tip is pinned at the origin (its position at every node); its force lies in the friction
  cone |F_x| <= mu F_y, F_y >= 0 (no slipping, no pulling). The right tip swings above the ground
  and lands at the step length at t = T. Why: the compliant ground's stiff springs (1e5 N/m) make the
  collocation problem stiff and its complementarity non-smooth; the rigid stance model is the
  standard of the field (RABBIT, Westervelt et al.) and keeps the NLP small and well conditioned.
* impact (rigid, inelastic, at t = T): A(q_N) (q'^+ - q'^-_N) = J_R(q_N)^T Lambda and
  J_R(q_N) q'^+ = 0; the impulse Lambda lies in the friction cone;
* periodicity with the legs swapped: q_0 = swap(q_N) - step, q'_0 = swap(q'^+);
* cost: the integral of |M|^2 (trapezoidal), moment limits |M| <= M_max, knee stops gamma >= knee_min
  (straight legs under an upright torso make the point-mass A(q) singular).

`solve()` returns a `Gait` (arrays on the grid) with IPOPT's status, iterations and timings;
`Gait.save` writes PATH.npz and PATH.json as a pair, read back whole by `load_gait`. `bipedsym ocp`
writes nothing when IPOPT does not converge (`Gait.success` false) and exits 1.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from bipedsym import __version__, _io, model
from bipedsym._settings import Settings, integer, one_of, quantity
from bipedsym.model import backends
from bipedsym.model.kinematics import leg_ik
from bipedsym.model.params import Params

SWAP = np.array([0, 1, 2, 4, 3, 6, 5])  # left <-> right in q
#: Most grid intervals a gait problem may ask for (the NLP grows linearly in N; 1000 is far past any need).
MAX_NODES = 1000


@dataclass(frozen=True, kw_only=True)
class GaitSettings(Settings):
    """Settings of the gait problem (SI units)."""

    nodes: int = integer(40, "grid intervals N", ge=4, le=MAX_NODES)
    step_length: float = quantity(0.4, "m", "step length", gt=0, le=2.0)
    step_time: float = quantity(0.45, "s", "step duration T (speed = step_length / step_time)", gt=0, le=10.0)
    moment_limit: float = quantity(150.0, "N m", "joint moment limit |M|", gt=0, le=1.0e4)
    mu: float = quantity(0.7, "-", "friction coefficient of the stance tip and the impact", gt=0, le=10.0)
    clearance: float = quantity(0.03, "m", "swing-tip height at mid-step", ge=0, lt=0.5)
    collocation: str = one_of("backward_euler", ("backward_euler", "trapezoidal"), "collocation scheme")
    knee_min: float = quantity(0.15, "rad", "knee stop (also keeps A(q) away from its straight-leg singularity)",
                               ge=0, lt=math.pi)
    torso_height: float = quantity(1.2, "m", "initial guess of y0", gt=0, le=10.0)
    force_weight: float = quantity(1e-6, "(N m)^2/N^2", "weight of the stance force in the cost (regularisation)",
                                   ge=0, le=1.0)
    max_iter: int = integer(1000, "IPOPT iterations at most", ge=1, le=1_000_000)
    tol: float = quantity(1e-6, "-", "IPOPT's convergence tolerance", gt=0, le=1.0)
    print_level: int = integer(0, "IPOPT's output verbosity (0: silent; 5: its iteration log)", ge=0, le=12)

    what = "gait setting"

    @property
    def speed(self) -> float:
        return self.step_length / self.step_time


#: What `Gait.save` writes: arrays to PATH.npz, the rest (and the version) to PATH.json.
GAIT_ARRAYS = ("t", "q", "qd", "M", "F", "qdd", "qd_plus", "impulse")
GAIT_META = ("status", "success", "iterations", "solve_time_s", "ipopt_time_s", "build_time_s", "objective", "params",
             "settings", "simulator_check")


@dataclass
class Gait:
    """An optimised step on the grid: t (N+1,), q, qd (N+1, 7), M (N+1, 4), F (N+1, 4) with the
    stance (left) tip force in F[:, :2] and zeros for the swing tip; plus IPOPT's report."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    M: np.ndarray
    F: np.ndarray
    qd_plus: np.ndarray
    impulse: np.ndarray
    status: str
    success: bool
    iterations: int
    solve_time_s: float  # wall time of the solve call (IPOPT plus CasADi's expansion of the problem)
    ipopt_time_s: float  # time IPOPT reports for itself
    build_time_s: float
    objective: float
    params: dict
    settings: dict = field(default_factory=dict)
    simulator_check: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> Path:
        """Write PATH (.npz: t, q, qd, M, F, qdd, qd_plus, impulse) and PATH.json as a pair (both to
        temporary files, then renamed; the json records the npz's SHA-256, see `bipedsym._io`)."""
        arrays = {k: getattr(self, k) for k in GAIT_ARRAYS}
        meta = {k: getattr(self, k) for k in GAIT_META}
        meta["version"] = __version__
        return _io.write_pair(path, arrays, meta)


def load_gait(path: str | Path) -> Gait:
    """A gait written by `Gait.save` (PATH.npz and PATH.json); refuses one file without the other,
    or two from different runs, with a ValueError naming the file."""
    arrays, meta = _io.read_pair(path, what="gait", remedy="create it with `make ocp`")
    missing = [k for k in GAIT_ARRAYS if k not in arrays]
    if missing:
        raise ValueError(f"{path} lacks arrays {missing}")
    recorded: dict[str, Any] = {k: meta.get(k) for k in GAIT_META}  # values read from the JSON
    return Gait(**{k: arrays[k] for k in GAIT_ARRAYS}, **recorded)


def initial_guess(p: Params, s: GaitSettings) -> np.ndarray:
    """q on the grid (N+1, 7): hip moving at constant speed over the pinned left tip, the right tip
    swinging from -L to +L along a parabola of height `clearance`."""
    N, L = s.nodes, s.step_length
    qs = np.zeros((N + 1, 7))
    for k in range(N + 1):
        tau = k / N
        alpha = 0.05
        x0 = -L / 2 + tau * L
        hip_x, hip_y = x0 - p.r0 * math.sin(alpha), s.torso_height - p.r0 * math.cos(alpha)
        right_x, right_y = -L + 2 * L * tau, 4 * s.clearance * tau * (1 - tau)
        phi_L, gamma_L = leg_ik(0.0 - hip_x, 0.0 - hip_y, p.l1, p.l2)  # the left tip at the origin
        phi_R, gamma_R = leg_ik(right_x - hip_x, right_y - hip_y, p.l1, p.l2)
        qs[k] = [x0, s.torso_height, alpha, alpha + phi_L, alpha + phi_R, gamma_L, gamma_R]
    return qs


def solve(p: Params | None = None, settings: GaitSettings | None = None) -> Gait:
    """Build and solve the gait problem (see the module docstring)."""
    p, s = p or Params(), settings or GaitSettings()
    t_build = time.perf_counter()
    N, T, L = s.nodes, s.step_time, s.step_length
    h = T / N
    A_f, b_f = backends.casadi_function("mass_matrix"), backends.casadi_function("rhs")
    tips_f, J_f = backends.casadi_function("foot_positions"), backends.casadi_function("foot_jacobian")
    pv = ca.DM(p.as_array())

    opti = ca.Opti()
    Q = opti.variable(7, N + 1)
    V = opti.variable(7, N + 1)
    Acc = opti.variable(7, N + 1)
    U = opti.variable(4, N + 1)
    Fs = opti.variable(2, N + 1)
    V_plus = opti.variable(7)
    Lam = opti.variable(2)

    zeros2 = ca.DM.zeros(2, 1)
    for k in range(N + 1):
        q, v = Q[:, k], V[:, k]
        F = ca.vertcat(Fs[:, k], zeros2)
        opti.subject_to(A_f(q, pv) @ Acc[:, k] == b_f(q, v, U[:, k], F, pv))
        tips = tips_f(q, pv)
        if k > 0:  # at k = 0 the pin follows from periodicity and the landing point (no redundant rows)
            opti.subject_to(tips[0:2] == 0)  # left tip pinned at the origin
        if 0 < k < N:
            opti.subject_to(tips[3] >= 0)  # right tip above the ground
        opti.subject_to(Fs[1, k] >= 0)
        opti.subject_to(opti.bounded(-s.mu * Fs[1, k], Fs[0, k], s.mu * Fs[1, k]))
        opti.subject_to(opti.bounded(-s.moment_limit, U[:, k], s.moment_limit))
        opti.subject_to(opti.bounded(s.knee_min, Q[5:7, k], 2.5))  # knee stop: no hyperextension
        if k < N and s.collocation == "trapezoidal":
            opti.subject_to(Q[:, k + 1] == Q[:, k] + h / 2 * (V[:, k] + V[:, k + 1]))
            opti.subject_to(V[:, k + 1] == V[:, k] + h / 2 * (Acc[:, k] + Acc[:, k + 1]))
        elif k < N:  # backward Euler: each interval uses its end point's velocity and acceleration
            opti.subject_to(Q[:, k + 1] == Q[:, k] + h * V[:, k + 1])
            opti.subject_to(V[:, k + 1] == V[:, k] + h * Acc[:, k + 1])
    opti.subject_to(tips_f(Q[:, N // 2], pv)[3] >= s.clearance)
    # Heel strike of the right tip at the step length.
    qN = Q[:, N]
    tipsN = tips_f(qN, pv)
    opti.subject_to(tipsN[2] == L)
    opti.subject_to(tipsN[3] == 0)
    JR = J_f(qN, pv)[2:4, :]
    opti.subject_to(A_f(qN, pv) @ (V_plus - V[:, N]) == JR.T @ Lam)
    opti.subject_to(JR @ V_plus == 0)
    opti.subject_to(Lam[1] >= 0)
    opti.subject_to(opti.bounded(-s.mu * Lam[1], Lam[0], s.mu * Lam[1]))
    # Periodicity with the legs swapped (and the step length taken off x).
    shift = ca.DM([L, 0, 0, 0, 0, 0, 0])
    opti.subject_to(Q[:, 0] == Q[SWAP.tolist(), N] - shift)
    opti.subject_to(V[:, 0] == V_plus[SWAP.tolist()])

    cost: ca.MX | int = 0
    for k in range(N):
        cost += h / 2 * (ca.sumsqr(U[:, k]) + ca.sumsqr(U[:, k + 1]))
    # A tiny weight on the stance force: near straight-leg postures the point-mass A(q) is nearly
    # singular and force along the leg costs nothing, which leaves the KKT system without curvature.
    cost += s.force_weight * h * ca.sumsqr(Fs)
    opti.minimize(cost)

    guess = initial_guess(p, s)
    opti.set_initial(Q, guess.T)
    vel = np.gradient(guess, h, axis=0)
    opti.set_initial(V, vel.T)
    opti.set_initial(Acc, np.gradient(vel, h, axis=0).T)
    opti.set_initial(Fs, np.tile([[0.0], [p.weight]], (1, N + 1)))
    opti.set_initial(V_plus, vel[-1])
    opti.solver("ipopt", {"expand": True, "print_time": False, "record_time": True},
                {"max_iter": s.max_iter, "tol": s.tol, "print_level": s.print_level, "sb": "yes"})
    build_time = time.perf_counter() - t_build
    t_solve = time.perf_counter()
    try:
        sol = opti.solve()
        value, stats = sol.value, sol.stats()
    except RuntimeError:
        value, stats = opti.debug.value, opti.stats()
    solve_time = time.perf_counter() - t_solve
    Fv = np.asarray(value(Fs)).reshape(2, N + 1).T
    return Gait(
        t=np.linspace(0.0, T, N + 1),
        q=np.asarray(value(Q)).T, qd=np.asarray(value(V)).T, qdd=np.asarray(value(Acc)).T,
        M=np.asarray(value(U)).T, F=np.hstack([Fv, np.zeros((N + 1, 2))]),
        qd_plus=np.asarray(value(V_plus)).ravel(), impulse=np.asarray(value(Lam)).ravel(),
        status=stats["return_status"], success=bool(stats["success"]), iterations=int(stats["iter_count"]),
        solve_time_s=solve_time, ipopt_time_s=float(stats.get("t_wall_total", float("nan"))),
        build_time_s=build_time, objective=float(value(cost)),
        params=p.as_dict(), settings=dataclasses.asdict(s),
    )


def dynamics_residual(gait: Gait, p: Params) -> np.ndarray:
    """max |A(q) q'' - b(q, q', M, F)| per node with the NumPy backend, independent of the CasADi graph."""
    A = model.mass_matrix(gait.q, p)
    b = model.rhs(gait.q, gait.qd, gait.M, gait.F, p)
    return np.abs(np.einsum("nij,nj->ni", A, gait.qdd) - b).max(axis=1)


def figures(gait: Gait, p: Params, out_dir) -> list:
    """Joint trajectories and moments of the gait, and an animation of a few steps."""
    from bipedsym.pipeline import figures as plots

    plt = plots.plt
    out_dir = Path(out_dir)
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for j, name in enumerate(plots.COORDS[2:]):
        axes[0].plot(gait.t, gait.q[:, 2 + j], label=name)
    axes[0].set_ylabel("angle [rad]")
    axes[0].legend(ncol=5, fontsize=8)
    for j, name in enumerate(("M_L1", "M_R1", "M_L2", "M_R2")):
        axes[1].plot(gait.t, gait.M[:, j], label=name)
    axes[1].set_ylabel("moment [N m]")
    axes[1].legend(ncol=4, fontsize=8)
    axes[2].plot(gait.t, gait.F[:, 0], label="F_Lx")
    axes[2].plot(gait.t, gait.F[:, 1], label="F_Ly")
    axes[2].set_ylabel("stance force [N]")
    axes[2].set_xlabel("t [s]")
    axes[2].legend(fontsize=8)
    axes[0].set_title(f"Optimised step: {gait.settings['step_length']} m in {gait.settings['step_time']} s "
                      f"({gait.status}, {gait.iterations} iterations)")
    paths = [plots.save(fig, out_dir / "gait.png")]
    # Four steps: each repeats the first with the legs swapped and x advanced by the step length.
    L = gait.settings["step_length"]
    steps = []
    for i in range(4):
        q = gait.q[:, SWAP] if i % 2 else gait.q.copy()
        q[:, 0] += i * L
        steps.append(q[:-1])
    q_all = np.concatenate(steps)
    ground = np.array([[-1.0, 0.0], [4 * L + 1.0, 0.0]])
    paths.append(plots.animation(q_all, ground, p, out_dir / "gait.gif", every=1, seconds=None, fps=20))
    return paths


def surrogate_example(surrogate, q0, *, horizon: int = 40, target_dy0: float = -0.03, moment_limit: float = 150.0,
                      print_level: int = 0) -> dict:
    """A short optimal-control problem on the trained networks instead of the physics.

    Over `horizon` samples (5 ms each), find the moments M_k that lower the torso by `target_dy0`
    while spending the least sum of |M|^2, subject to q_k = surrogate(M_k, q_{k-1}) (the networks,
    exported with `Surrogate.to_casadi`). Returns the moments, the predicted coordinates and IPOPT's
    status.
    """
    step = surrogate.to_casadi()
    opti = ca.Opti()
    U = opti.variable(4, horizon)
    Qs = [ca.DM(q0)]
    for k in range(horizon):
        Qs.append(step(U[:, k], Qs[-1]))
    cost = 1e-4 * ca.sumsqr(U) + 1e4 * (Qs[-1][1] - (q0[1] + target_dy0)) ** 2
    opti.minimize(cost)
    opti.subject_to(opti.bounded(-moment_limit, ca.vec(U), moment_limit))
    opti.solver("ipopt", {"print_time": False}, {"print_level": print_level, "sb": "yes", "max_iter": 300})
    try:
        sol = opti.solve()
        value, stats = sol.value, sol.stats()
    except RuntimeError:
        value, stats = opti.debug.value, opti.stats()
    M = np.asarray(value(U)).T
    q = np.asarray(value(ca.horzcat(*Qs[1:]))).T
    return {"M": M, "q": q, "status": stats["return_status"], "success": bool(stats["success"]),
            "iterations": int(stats["iter_count"])}
