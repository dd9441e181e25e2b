"""A history policy's input: the window of its K last noisy observations and the K − 1 actions between them
(issue 15, "estimator vs history policy").

Instead of an estimator that turns the noisy observations into a state for an unchanged policy, the policy
itself takes the window, flattened, and learns under noise augmentation over a range of σ. At test time the
window is built from what the policy saw and did; before an episode's start its first observation repeats and
the actions are 0, as in training.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from rail.errors import RailError
from rail.models.nets import read_model, write_payload


@dataclass(frozen=True)
class HistorySpec:
    """The evaluation's estimator protocol for a history policy (`past_actions` 0: observations alone)."""

    window: int
    past_actions: int  # action dims of each past action in the input

    def input_dim(self, obs_dim: int) -> int:
        return self.window * obs_dim + (self.window - 1) * self.past_actions

    def for_seed(self, k: int) -> HistorySpec:
        return self  # the same window for every seed

    def start(self) -> History:
        return History(self)


class History:
    """One batch of episodes' windows, (N seeds, B episodes) or (N, B) of rows."""

    def __init__(self, spec: HistorySpec) -> None:
        self.spec = spec

    def reset(self, obs: np.ndarray) -> np.ndarray:
        self.obs = np.repeat(obs[..., None, :], self.spec.window, axis=-2)
        self.act = np.zeros((*obs.shape[:-1], self.spec.window - 1, self.spec.past_actions))
        return self._flat()

    def step(self, action: np.ndarray, obs: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
        self.obs = np.concatenate([self.obs[..., 1:, :], obs[..., None, :]], axis=-2)
        if self.spec.window > 1:
            past = action[..., None, : self.spec.past_actions]
            self.act = np.concatenate([self.act[..., 1:, :], past], axis=-2)
        return self._flat()

    def _flat(self) -> np.ndarray:
        lead = self.obs.shape[:-2]
        return np.concatenate([self.obs.reshape(*lead, -1), self.act.reshape(*lead, -1)], axis=-1)


def window_rows(episode: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices (M, k) of each row's last k observations within its episode (the first repeated before
    its start) and (M, k − 1) of the actions between them (−1 before the start, where the action is 0).
    Rows must be in time order within each episode."""
    m = len(episode)
    first = np.r_[True, episode[1:] != episode[:-1]]
    start = np.maximum.accumulate(np.where(first, np.arange(m), 0))
    idx = np.maximum(np.arange(m)[:, None] - np.arange(k - 1, -1, -1)[None], start[:, None])
    act = idx[:, 1:] - 1  # the action taken before each later observation
    return idx, np.where(act >= start[:, None], act, -1)


@dataclass(frozen=True)
class NoisyWindows:
    """Training inputs: every row's window of clean observations plus N(0, s²), s ~ U[0, sigma_max] drawn per
    window (0 for a share `clean`), afresh at every draw, so the policy is never told the test σ."""

    obs: torch.Tensor  # (M, obs_dim) clean observations, raw units
    action: torch.Tensor  # (M, act_dim)
    idx: torch.Tensor  # (R, k) observation rows of each training row's window
    past: torch.Tensor  # (R, k − 1) action rows, −1 before an episode's start
    spec: HistorySpec
    sigma_max: float
    clean: float
    generator: torch.Generator

    def __call__(self, rows: torch.Tensor) -> torch.Tensor:
        """The flattened inputs of training rows `rows` (any shape)."""
        scale = torch.rand(*rows.shape, 1, 1, generator=self.generator) * self.sigma_max
        scale = scale * (torch.rand(*rows.shape, 1, 1, generator=self.generator) >= self.clean)
        window = self.obs[self.idx[rows]]
        window = window + scale * torch.randn(window.shape, generator=self.generator, dtype=window.dtype)
        past_rows = self.past[rows]
        past = self.action[past_rows.clamp(min=0)] * (past_rows >= 0).unsqueeze(-1)
        return torch.cat([window.flatten(-2), past[..., : self.spec.past_actions].flatten(-2)], -1)


def save_history(path: Path, spec: HistorySpec) -> None:
    write_payload(path, {"class": "HistorySpec", "kwargs": asdict(spec), "state": {}, "extra": {}})


def load_history(path: Path, *, act_dim: int) -> HistorySpec:
    spec = HistorySpec(**read_model(path)["kwargs"])
    if spec.past_actions not in (0, act_dim):
        raise RailError(
            f"{path}: field 'past_actions' is {spec.past_actions}, the dataset's actions have {act_dim} dims "
            "(rerun `dvc repro`)"
        )
    return spec
