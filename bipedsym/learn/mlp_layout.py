"""The flat parameter vector of an n_inputs - n_hidden (tanh) - 1 (linear) network, named once.

theta (P,), P = (I + 2) H + 1, holds W1 (H, I) row-major, b1 (H), w2 (H), b2: the order of the torch
module's `parameters()` (hidden.weight, hidden.bias, out.weight, out.bias;
`bipedsym.learn.networks.MLP`), what LM optimises, what the C kernels of `bipedsym.learn.mlp_kernel`
read and what `bipedsym.learn.surrogate` evaluates. The network's output is w2 . tanh(W1 x + b1) + b2.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MLPLayout:
    """Where each weight of an n_inputs - n_hidden - 1 network lies in its flat parameter vector.

    `W1`, `b1`, `w2` are slices (W1's entries row by row), `b2` an index, `size` the length P.
    `split(theta)` returns the views (W1 (H, I), b1 (H,), w2 (H,), b2 scalar) of a NumPy array or a
    torch tensor (P,); rows of a (P, ...) array indexed by the slices are the same parameters'.
    """

    n_inputs: int
    n_hidden: int

    @property
    def W1(self) -> slice:
        return slice(0, self.n_hidden * self.n_inputs)

    @property
    def b1(self) -> slice:
        start = self.W1.stop
        return slice(start, start + self.n_hidden)

    @property
    def w2(self) -> slice:
        start = self.b1.stop
        return slice(start, start + self.n_hidden)

    @property
    def b2(self) -> int:
        return self.w2.stop

    @property
    def size(self) -> int:
        """P = (n_inputs + 2) n_hidden + 1."""
        return self.b2 + 1

    def split(self, theta):
        """(W1 (H, I), b1 (H,), w2 (H,), b2) views of theta (P,), NumPy or torch."""
        return theta[self.W1].reshape(self.n_hidden, self.n_inputs), theta[self.b1], theta[self.w2], theta[self.b2]
