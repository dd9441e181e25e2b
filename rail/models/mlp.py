"""An MLP with N independent seeds stacked in its weights, so that N models train as one.

Weights are (N, in, out) and each layer is one `baddbmm`: N seeds cost far less than N separate models on a
CPU, because each kernel call does N times the work. Seed k is initialised from its own generator, exactly as a
single `nn.Linear` stack would be, so its numbers do not depend on how many seeds share the stack.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch
from torch import nn


class StackedMLP(nn.Module):
    """x (N, B, in) -> (N, B, out); ReLU between the hidden layers."""

    def __init__(self, n_models: int, sizes: list[int], seeds: list[int]) -> None:
        super().__init__()
        if len(seeds) != n_models:
            raise ValueError(f"need one seed per model: {n_models} models, {len(seeds)} seeds")
        self.n_models, self.sizes = n_models, list(sizes)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        generators = [torch.Generator().manual_seed(s) for s in seeds]
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)  # nn.Linear's default initialisation
            w = torch.stack([(torch.rand(fan_in, fan_out, generator=g) * 2 - 1) * bound for g in generators])
            b = torch.stack([(torch.rand(1, fan_out, generator=g) * 2 - 1) * bound for g in generators])
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x

    def jacobian(self, x: torch.Tensor, outputs: slice = slice(None)) -> torch.Tensor:
        """∂ out[..., outputs] / ∂x at x (N, B, in) -> (N, B, k, in), k the outputs kept.

        The chain of weights and ReLU masks (ReLU' = 1 where the pre-activation is > 0, as autograd has it),
        walked from the outputs so that its width is k: exact, differentiable in the weights, and cheaper than
        k vmapped backward passes.
        """
        masks, h = [], x
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if i < last:
                h = torch.baddbmm(b, h, w)
                masks.append((h > 0).to(h.dtype))
                h = torch.relu(h)
        n, rows = x.shape[0], x.shape[1]
        g = self.weights[-1][:, :, outputs].transpose(1, 2)  # (N, k, last hidden)
        g = g[:, None].expand(n, rows, *g.shape[1:])
        for w, mask in zip(reversed(self.weights[:-1]), reversed(masks), strict=True):
            g = g * mask[:, :, None]
            k, width = g.shape[2], g.shape[3]
            g = torch.bmm(g.reshape(n, rows * k, width), w.transpose(1, 2)).reshape(n, rows, k, -1)
        return g

    def numpy_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(W (N, in, out), b (N, 1, out)) per layer, float32, for fast inference without torch."""
        return [
            (w.detach().numpy().copy(), b.detach().numpy().copy())
            for w, b in zip(self.weights, self.biases, strict=True)
        ]


def numpy_forward(layers: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """The same forward pass in numpy: x (N, B, in) -> (N, B, out)."""
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        x = np.matmul(x, w) + b
        if i < last:
            np.maximum(x, 0.0, out=x)
    return x
