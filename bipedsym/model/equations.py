"""The biped's equations of motion A(q) q'' = b(q, q', M, F) (paper Eq. 4), plain arrays in and out.

Shapes (leading batch axes ``...`` broadcast between arguments):

- ``q``  : (..., 7) [x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R], m and rad (Eq. 1)
- ``qd`` : (..., 7) time derivatives, m/s and rad/s
- ``M``  : (..., 4) joint moments [M_L1, M_R1, M_L2, M_R2], N m (Eq. 2); a positive moment drives
  its joint angle positive
- ``F``  : (..., 4) tip forces [F_Lx, F_Ly, F_Rx, F_Ry], N (Eq. 3), x forward, y up
- ``p``  : a `Params`, or a parameter array (..., 13) from `Params.as_array()` for batches of robots

Every function takes ``backend="numpy"`` (default, the readable reference) or ``"casadi"`` (the
serialized functions that optimal control reuses); both come from the same derivation and agree
to rounding.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from bipedsym._settings import Interval
from bipedsym._validate import choice, finite_array
from bipedsym.model import backends
from bipedsym.model.params import Params

N_PARAMS = len(Params.names())
#: The generalised coordinates' names, q's order (the paper's symbols; emitted by the derivation).
COORDINATES: tuple[str, ...] = tuple(backends.numpy_model.COORDINATES)


#: Body parameters as the model functions take them: a `Params`, or its vector (13,) in `Params.names()` order.
ParamsLike = Params | ArrayLike


def _params(p) -> np.ndarray:
    if isinstance(p, Params):
        return p.as_array()
    a = finite_array(p, "p", N_PARAMS)
    # Same rules as Params: lengths, masses and COM distances > 0, g and inertias >= 0.
    if np.any(a[..., :9] <= 0) or np.any(a[..., 9:] < 0):
        raise ValueError(
            f"p must hold lengths, masses and COM distances > 0 and g, inertias >= 0 in the order "
            f"{list(Params.names())}; got {a if a.ndim == 1 else 'a batch with bad entries'}"
        )
    return a


def _call(name: str, backend: str, **arrays) -> np.ndarray:
    choice(backend, "backend", backends.BACKENDS)
    sizes = {"q": 7, "qd": 7, "M": 4, "F": 4}
    args = [finite_array(v, k, sizes[k]) if k != "p" else _params(v) for k, v in arrays.items()]
    with np.errstate(all="ignore"):  # an overflow is refused below, by name, not warned of
        out = backends.evaluate(name, backend, *args)
    if not np.all(np.isfinite(out)):  # finite inputs too large for float64 (|q'| ~ 1e154 squares to inf)
        raise ValueError(f"{name} overflows for these inputs: they are finite, but the result is not (values this "
                         f"large describe no motion of the robot)")
    return out


def mass_matrix(q: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """Inertia matrix A(q), (..., 7, 7), symmetric positive definite; kg, kg m, kg m^2."""
    return _call("mass_matrix", backend, q=q, p=p)


def rhs(q: ArrayLike, qd: ArrayLike, M: ArrayLike, F: ArrayLike, p: ParamsLike, *,
        backend: str = "numpy") -> np.ndarray:
    """Right-hand side b(q, q', M, F) of A q'' = b, (..., 7); N and N m."""
    return _call("rhs", backend, q=q, qd=qd, M=M, F=F, p=p)


def accelerations(q: ArrayLike, qd: ArrayLike, M: ArrayLike, F: ArrayLike, p: ParamsLike, *,
                  backend: str = "numpy") -> np.ndarray:
    """q'' solving A(q) q'' = b(q, q', M, F), (..., 7); m/s^2 and rad/s^2."""
    A = mass_matrix(q, p, backend=backend)
    b = rhs(q, qd, M, F, p, backend=backend)
    A, b = np.broadcast_arrays(A, b[..., None])
    return np.linalg.solve(A, b)[..., 0]


def foot_positions(q: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """Leg-tip positions [x_L, y_L, x_R, y_R], (..., 4), m; same order as F."""
    return _call("foot_positions", backend, q=q, p=p)


def foot_velocities(q: ArrayLike, qd: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """Leg-tip velocities [xd_L, yd_L, xd_R, yd_R], (..., 4), m/s."""
    return _call("foot_velocities", backend, q=q, qd=qd, p=p)


def foot_jacobian(q: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """d[x_L, y_L, x_R, y_R]/dq, (..., 4, 7); the tip forces enter b as J^T F."""
    return _call("foot_jacobian", backend, q=q, p=p)


def joint_positions(q: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """[torso top, hip, knee L, tip L, knee R, tip R] as (x, y) rows, (..., 6, 2), m."""
    flat = _call("joint_positions", backend, q=q, p=p)
    return flat.reshape(flat.shape[:-1] + (6, 2))


def center_of_mass(q: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """Centre of mass of the whole robot (x, y), (..., 2), m."""
    return _call("center_of_mass", backend, q=q, p=p)


def center_of_mass_velocity(q: ArrayLike, qd: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """Velocity of the whole robot's centre of mass, (..., 2), m/s."""
    return _call("center_of_mass_velocity", backend, q=q, qd=qd, p=p)


def kinetic_energy(q: ArrayLike, qd: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """T = 1/2 q'^T A q', (...), J."""
    return _call("kinetic_energy", backend, q=q, qd=qd, p=p)


def potential_energy(q: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """V = g sum m_i y_i, (...), J (zero at y = 0)."""
    return _call("potential_energy", backend, q=q, p=p)


def energy(q: ArrayLike, qd: ArrayLike, p: ParamsLike, *, backend: str = "numpy") -> np.ndarray:
    """Total mechanical energy T + V, (...), J."""
    return _call("energy", backend, q=q, qd=qd, p=p)


def generalized_moments(M: ArrayLike) -> np.ndarray:
    """Generalised force of the joint moments, (..., 7): M_L1, M_R1 on beta_L, beta_R, M_L2, M_R2 on gamma."""
    M = finite_array(M, "M", 4)
    return np.concatenate([np.zeros(M.shape[:-1] + (3,)), M], axis=-1)


def standing_state(p: Params, *, knee: float = 0.2, spread: float = 0.0,
                   y_clearance: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """An upright standing posture (q, qd) at rest: knees bent by `knee` rad, the legs spread by
    +-`spread` rad (left forward), the lower tip `y_clearance` above y = 0.

    Not the fully straight posture: with point masses, A(q) is singular when every mass lies on one
    line (upright torso, straight legs under it) - the massless hip and knees can then move while
    no mass does. The default 0.2 rad keeps A's smallest eigenvalue near 1e-2 kg m^2. With
    spread = 0 the tips meet under the hip (the robot balances on a point); spread > 0 gives it a
    base to stand on.
    """
    if not isinstance(p, Params):
        raise TypeError(f"p must be a bipedsym Params, got {type(p).__name__}")
    knee = Interval(ge=0.0, lt=math.pi).check("knee", knee, "rad", "knee flexion")
    spread = Interval(gt=-math.pi / 2, lt=math.pi / 2).check("spread", spread, "rad")
    y_clearance = Interval().check("y_clearance", y_clearance, "m")
    half = knee / 2
    q = np.array([0.0, 0.0, 0.0, spread + half, -spread + half, knee, knee])
    # Height of each tip below the hip: thigh at -(beta), shank at -(beta) + knee from the vertical.
    drop = [p.l1 * np.cos(q[3 + j]) + p.l2 * np.cos(knee - q[3 + j]) for j in (0, 1)]
    q[1] = p.r0 + max(drop) + y_clearance
    return q, np.zeros(7)
