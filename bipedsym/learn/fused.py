"""The state models' output networks as one network: side by side on normalised values
(`joint_weights`), and with the normalisation folded in, as one step on raw values (`FusedNetwork`),
which the rollouts, the compiled rollout kernel and the CasADi export evaluate."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

_ONE = np.ones(1)


def joint_weights(nets: Sequence[dict]) -> dict[str, np.ndarray]:
    """The output networks as one network on normalised values, side by side.

    All networks are fitted on the same inputs, so they share one input normaliser
    x_n = (x - o) g - 1 (MapMinMax); their hidden layers are stacked (sum of the hidden sizes rows)
    and the output layer is block-diagonal: y_n = W2 tanh(W1 x_n + b1) + b2, (14,), with each
    output's own de-normalisation y = (y_n + 1) / g_y + o_y. The joint rollout model starts from
    this and lets every weight move.
    """
    x_gain, x_offset = nets[0]["x_gain_"], nets[0]["x_offset_"]
    for net in nets[1:]:
        if not (np.array_equal(net["x_gain_"], x_gain) and np.array_equal(net["x_offset_"], x_offset)):
            raise ValueError(f"network {net['name']} has its own input normaliser; the networks must share one")
    n_in = x_gain.size
    w1s, b1s, w2s, b2 = [], [], [], []
    for net in nets:
        h, theta = int(net["hidden"]), net["theta"]
        w1s.append(theta[:h * n_in].reshape(h, n_in))
        b1s.append(theta[h * n_in:h * n_in + h])
        w2s.append(theta[h * n_in + h:h * n_in + 2 * h])
        b2.append(float(theta[-1]))
    W2 = np.zeros((len(nets), sum(w.size for w in w2s)))
    at = 0
    for n, w2 in enumerate(w2s):
        W2[n, at:at + w2.size] = w2
        at += w2.size
    return {"W1": np.concatenate(w1s), "b1": np.concatenate(b1s), "W2": W2, "b2": np.array(b2),
            "x_gain": np.array(x_gain, dtype=float), "x_offset": np.array(x_offset, dtype=float),
            "y_gain": np.array([float(net["y_gain_"][0]) for net in nets]),
            "y_offset": np.array([float(net["y_offset_"][0]) for net in nets])}


class FusedNetwork:
    """A joint network (`joint_weights`) as one step on raw values, d = W2 tanh(W1 x + b1) + b2,
    normalisation folded in: W1' = W1 diag(g), b1' = b1 + W1 (-1 - g o), W2' = diag(1 / g_y) W2,
    b2' = (b2 + 1) / g_y + o_y (MapMinMax's ymin is -1)."""

    def __init__(self, joint: Mapping[str, np.ndarray]):
        W1, g, o = joint["W1"], joint["x_gain"], joint["x_offset"]
        self.W1 = W1 * g
        self.b1 = joint["b1"] + W1 @ (-1.0 - g * o)
        self.W2 = joint["W2"] / joint["y_gain"][:, None]
        self.b2 = (joint["b2"] + 1.0) / joint["y_gain"] + joint["y_offset"]
        self.W1T, self.W2T = self.W1.T.copy(), self.W2.T.copy()
        self._one: tuple[float, np.ndarray] | None = None  # (dt, the one-row step's second layer)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Increments (n, 14) of inputs X (n, F)."""
        return np.tanh(X @ self.W1T + self.b1) @ self.W2T + self.b2

    def state_step(self, X: np.ndarray, q_prev: np.ndarray, qd_prev: np.ndarray, dt: float
                   ) -> tuple[np.ndarray, np.ndarray]:
        """q[k], q'[k] (n, 7) = q_prev + dt qd_prev + d[:, :7], qd_prev + d[:, 7:] of the increments d.

        One row (n = 1, a rollout's step) costs the interpreter's overhead per array operation, not
        arithmetic: there the state update is folded into the second layer, one product of
        [tanh(W1 x + b1), q_prev, qd_prev, 1] (H + 15) with [[W2^T], [I, 0], [dt I, I], [b2]]: five
        NumPy calls in all, ~4 us (its sums in BLAS's order, so its last bits may differ from the
        batched rows')."""
        if len(X) != 1:
            d = self(X)
            return q_prev + dt * qd_prev + d[:, :7], qd_prev + d[:, 7:]
        one = self._one
        if one is None or one[0] != dt:
            eye = np.eye(7)
            aug = np.vstack([self.W2T, np.hstack([eye, 0 * eye]), np.hstack([dt * eye, eye]), self.b2[None]])
            one = self._one = (dt, aug)
        z = np.dot(X[0], self.W1T)
        z += self.b1
        np.tanh(z, out=z)
        out = np.dot(np.concatenate((z, q_prev[0], qd_prev[0], _ONE)), one[1])
        return out[None, :7], out[None, 7:]
