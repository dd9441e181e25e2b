"""The file beside a policy's model.pt that says what the policy acts on instead of the noisy observation: a
Kalman estimator (rail/models/kalman.py) or a history policy's window (rail/models/history.py)."""

from __future__ import annotations

from pathlib import Path

from rail.errors import RailError
from rail.models.history import HistorySpec, load_history, save_history
from rail.models.kalman import KalmanSpec, load_kalman, save_kalman
from rail.models.nets import read_model

ESTIMATOR_FILE = "estimator.pt"


def save_estimator(path: Path, spec: KalmanSpec | HistorySpec) -> None:
    (save_history if isinstance(spec, HistorySpec) else save_kalman)(path, spec)


def load_estimator(path: Path, *, obs_dim: int, act_dim: int, seeds: list[int]) -> KalmanSpec | HistorySpec:
    """A saved estimator, which must fit the data (dims) and the policies it serves (one per seed)."""
    if read_model(path)["class"] == "HistorySpec":
        return load_history(path, act_dim=act_dim)
    return load_kalman(path, obs_dim=obs_dim, act_dim=act_dim, seeds=seeds)


def check_policy_input(
    path: Path, policy_obs_dim: int, estimator: KalmanSpec | HistorySpec | None, obs_dim: int
) -> None:
    """The policy at `path` must take what its estimator gives (the observation's dims, or a window's)."""
    want = estimator.input_dim(obs_dim) if estimator is not None else obs_dim
    if policy_obs_dim != want:
        raise RailError(
            f"{path}: field 'obs_dim' is {policy_obs_dim}, the dataset in use and the policy's estimator give "
            f"{want} (rebuild the model from this dataset: `dvc repro`)"
        )
