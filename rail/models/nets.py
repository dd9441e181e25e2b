"""The policy and discriminator networks (the paper's appendix), seeds stacked, states z-scored inside.

Saved models hold their constructor arguments beside their weights and are rebuilt from them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from rail.errors import RailError
from rail.io import atomic_path
from rail.models.mlp import StackedMLP

LOG_2PI = math.log(2 * math.pi)
MEMBER_SEED_OFFSET = 1 << 24  # an ensemble member's init seed: apart from every seed's own


def _saved_kwargs(arguments: dict[str, Any]) -> dict[str, Any]:
    """A constructor's keyword arguments as plain lists and numbers, saved with the weights."""
    return {
        k: np.asarray(v).tolist() if isinstance(v, (np.ndarray, list)) else v
        for k, v in arguments.items()
        if k not in ("self", "__class__")
    }


class _ZScore(nn.Module):
    def __init__(self, mean: np.ndarray, std: np.ndarray) -> None:
        super().__init__()
        # torch.tensor copies: arrays from Ray's object store are read-only
        self.register_buffer("mean", torch.tensor(np.asarray(mean, np.float32)))
        self.register_buffer("std", torch.tensor(np.asarray(std, np.float32)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.mean) / self.std


class GaussianPolicy(nn.Module):
    """π(a|s) = N(μ(s), diag σ(s)²): an MLP outputs μ and log σ (clamped); evaluation acts with μ.
    `n_models` seeds are stacked; with `members` > 1 each seed is an ensemble of that many networks, trained
    alike on their own minibatches, whose mean μ is the seed's action (`net` stacks seed-major)."""

    def __init__(
        self,
        *,
        n_models: int,
        obs_dim: int,
        act_dim: int,
        hidden: list[int],
        seeds: list[int],
        obs_mean: np.ndarray,
        obs_std: np.ndarray,
        log_std_min: float,
        log_std_max: float,
        members: int = 1,
    ) -> None:
        super().__init__()
        self.kwargs = _saved_kwargs(locals())
        self.z = _ZScore(obs_mean, obs_std)
        self.net = StackedMLP(
            n_models * members, [obs_dim, *hidden, 2 * act_dim], member_seeds(seeds, members)
        )
        self.act_dim, self.log_std_min, self.log_std_max = act_dim, log_std_min, log_std_max

    @property
    def n_seeds(self) -> int:
        return self.kwargs["n_models"]

    @property
    def members(self) -> int:
        return self.kwargs.get("members", 1)  # a policy pickled before ensembles has none

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (N, B, obs_dim) -> mean, log_std, each (N, B, act_dim); N: every network of the stack."""
        out = self.net(self.z(obs))
        mean, log_std = out[..., : self.act_dim], out[..., self.act_dim :]
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def log_prob(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """log π(a|s), (N, B), in float32 even when the network ran under bfloat16 autocast."""
        mean, log_std = self(obs)
        return gaussian_log_prob(action, mean.float(), log_std.float())


def member_seeds(seeds: list[int], members: int) -> list[int]:
    """The init seed of every network of a stack of ensembles: member 0 of a seed has the seed's own (an
    ensemble of one is the plain policy), member m > 0 its own stream."""
    return [seed + m * MEMBER_SEED_OFFSET for seed in seeds for m in range(members)]


def gaussian_log_prob(action: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    return (-0.5 * ((action - mean) / log_std.exp()) ** 2 - log_std - 0.5 * LOG_2PI).sum(-1)


class Discriminator(nn.Module):
    """d(s, a) in [clip, 1 − clip]: an MLP on concat(z(s), a) with a sigmoid output."""

    def __init__(
        self,
        *,
        n_models: int,
        obs_dim: int,
        act_dim: int,
        hidden: list[int],
        seeds: list[int],
        obs_mean: np.ndarray,
        obs_std: np.ndarray,
        clip: float,
    ) -> None:
        super().__init__()
        self.kwargs = _saved_kwargs(locals())
        self.z = _ZScore(obs_mean, obs_std)
        self.net = StackedMLP(n_models, [obs_dim + act_dim, *hidden, 1], seeds)
        self.clip = clip

    def logit(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([self.z(obs), action], dim=-1)).squeeze(-1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """d(s, a), (N, B), clipped to [clip, 1 − clip]."""
        return torch.sigmoid(self.logit(obs, action)).clamp(self.clip, 1 - self.clip)


def save_model(path: Path, model: nn.Module, extra: dict[str, Any] | None = None) -> None:
    """A network that keeps its constructor arguments in `kwargs` (these, and the dynamics model)."""
    write_payload(
        path,
        {
            "class": type(model).__name__,
            "kwargs": model.kwargs,
            "state": model.state_dict(),
            "extra": extra or {},
        },
    )


def write_payload(path: Path, payload: dict[str, Any]) -> None:
    """What `read_model` reads: {"class", "kwargs", "state", "extra"}."""
    # through a file object: torch names the zip's root folder after a path's stem, and the temporary
    # file's random name would make every save of the same model different bytes
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        torch.save(payload, fh)


def read_model(path: Path) -> dict[str, Any]:
    """What `save_model` wrote: the class name, its kwargs, its state and the extra."""
    try:
        return torch.load(path, weights_only=True)
    except FileNotFoundError:
        raise RailError(f"{path}: model file not found (run `dvc repro` to build it)") from None
    except Exception as exc:
        raise RailError(f"{path}: not a rail model file ({type(exc).__name__}: {exc})") from None


def load_model(path: Path, *, obs_dim: int | None = None, act_dim: int | None = None) -> Any:
    """Rebuild a saved network; when dims are given they must match (they come from the dataset in use)."""
    payload = read_model(path)
    classes = {"GaussianPolicy": GaussianPolicy, "Discriminator": Discriminator}
    kwargs = payload["kwargs"]
    for name, want in (("obs_dim", obs_dim), ("act_dim", act_dim)):
        if want is not None and kwargs[name] != want:
            raise RailError(
                f"{path}: field '{name}' is {kwargs[name]}, the dataset in use has {want} "
                "(rebuild the model from this dataset: `dvc repro`)"
            )
    model = classes[payload["class"]](
        **{**kwargs, "obs_mean": np.array(kwargs["obs_mean"]), "obs_std": np.array(kwargs["obs_std"])}
    )
    model.load_state_dict(payload["state"])
    model.extra = payload["extra"]
    return model


def digest(*parts: Any) -> str:
    """16 hex digits of sha256 over these parts' numbers, in order: a module's state, a dataclass's fields,
    arrays, numbers, strings. Which exact weights and filter a run deployed: equal on one machine for the
    same training, and telling apart two trainings that differ in a float's last bit."""
    h = hashlib.sha256()
    for part in parts:
        _feed(h, part)
    return h.hexdigest()[:16]


def _feed(h: Any, part: Any) -> None:
    if isinstance(part, nn.Module):
        for name, tensor in part.state_dict().items():
            h.update(name.encode())
            h.update(tensor.detach().contiguous().numpy().tobytes())
    elif dataclasses.is_dataclass(part):
        for f in dataclasses.fields(part):
            h.update(f.name.encode())
            _feed(h, getattr(part, f.name))
    elif isinstance(part, str):
        h.update(part.encode())
    elif part is None:
        h.update(b"\0")
    else:
        h.update(np.asarray(part).tobytes())


def select_model(model: GaussianPolicy | Discriminator, k: int) -> Any:
    """Model k of a stack, as a stack of one (the online phase deploys one seed at a time); an ensemble's
    seed k keeps its members."""
    kwargs = model.kwargs
    members = kwargs.get("members", 1)
    one = type(model)(
        **{
            **kwargs,
            "n_models": 1,
            "seeds": [kwargs["seeds"][k]],
            "obs_mean": np.array(kwargs["obs_mean"]),
            "obs_std": np.array(kwargs["obs_std"]),
        }
    )
    with torch.no_grad():
        for dst, src in zip(one.net.parameters(), model.net.parameters(), strict=True):
            dst.copy_(src[k * members : (k + 1) * members])
    one.extra = getattr(model, "extra", {})
    return one
