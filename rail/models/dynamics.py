"""CCIL's learned dynamics model (Ke et al., `correct_il/models/nn_dynamics.py`), seeds stacked.

f(s, a) = Δs = s' − s: an MLP on normalised (s, a) predicts the normalised residual; `residual` undoes the
normalisation (CCIL's `WorldModel.f`), `predict` adds s back. One model per seed, all trained at once. Shared by
CCIL (its corrective labels) and Stable BC (the Jacobian of its closed loop). `fit_dynamics` is pure: no files;
`save_dynamics` / `load_dynamics` keep a model for the `dynamics` stage.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from tqdm import tqdm

from rail.config import _check, config_key
from rail.data.offline import OfflineData
from rail.errors import RailError
from rail.models.mlp import StackedMLP
from rail.models.nets import read_model, save_model

if TYPE_CHECKING:
    from rail.methods.offline import TrainingSet

EPS = 1e-8  # CCIL's guard in every normalisation (nn_dynamics.py:345-357)
SLACK_SEED_OFFSET = 1 << 20  # the slack net's seeds: apart from every dynamics net's

Lipschitz = Literal["none", "soft_sampling", "spectral_normalization", "slack"]


@dataclass(frozen=True)
class DynamicsSettings:
    """One env's dynamics model: CCIL's `dynamics` group of `config/<env>.yml` (defaults: hopper.yml:13-25)."""

    # [decision] the transitions it learns from: expert = D_E (CCIL, the RAIL paper), all = D_O
    data: Literal["expert", "all"] = "expert"
    lipschitz: Lipschitz = "soft_sampling"  # how the model's smoothness is controlled
    lipschitz_constraint: float = 2.0  # L: soft_sampling's bound, spectral_normalization's per-layer bound
    soft_penalty_weight: float = 5e-4  # soft_sampling: weight of the penalty
    soft_sampling_eps: float = 3e-4  # soft_sampling: std of the input perturbation
    soft_n_samples: int = 5  # soft_sampling: perturbations per row
    slack_weight: float = 1.0  # slack: reward on the mean slack
    hidden: list[int] = field(default_factory=lambda: [512, 512])
    lr: float = 1e-3
    weight_decay: float = 1e-5  # Adam's L2 term, as CCIL's optimiser has it
    epochs: int = 200  # passes over the rows, each floor(rows / batch_size) steps (CCIL's fit_model)
    batch_size: int = 512
    log_every: int = 20  # epochs

    def __post_init__(self) -> None:
        _check(self.lipschitz_constraint > 0, "lipschitz_constraint", "must be > 0")
        _check(
            self.soft_sampling_eps > 0 and self.soft_n_samples >= 1, "soft_sampling_eps", "eps > 0, n >= 1"
        )
        _check(self.epochs >= 1 and self.batch_size >= 1 and self.log_every >= 1, "epochs", "must be >= 1")
        _check(len(self.hidden) >= 1 and min(self.hidden) >= 1, "hidden", "must list layer widths >= 1")


# CCIL's four MuJoCo configs (config/{hopper,walker2d,ant,halfcheetah}.yml, the `dynamics` group)
CCIL_DYNAMICS: dict[str, DynamicsSettings] = {
    "Hopper-v5": DynamicsSettings(),
    "Walker2d-v5": DynamicsSettings(lipschitz="spectral_normalization"),
    "Ant-v5": DynamicsSettings(lipschitz="slack", soft_penalty_weight=0.5),
    "HalfCheetah-v5": DynamicsSettings(
        lipschitz="none",
        lipschitz_constraint=3.0,
        soft_penalty_weight=1e-3,
        hidden=[256, 256],
        epochs=500,
        batch_size=2048,
    ),
}


def settings_key(settings: DynamicsSettings) -> str:
    """Which stored model a method's dynamics settings name."""
    return config_key(dataclasses.asdict(settings))


def dynamics_for(envs: dict[str, DynamicsSettings], env_id: str, where: str) -> DynamicsSettings:
    if env_id not in envs:
        raise RailError(f"{where}: field 'dynamics' has no entry for {env_id} (has {sorted(envs)})")
    return envs[env_id]


class DynamicsModel(nn.Module):
    """N stacked models of Δs; inputs (N, B, ·). The normalisation is CCIL's: shift = mean, scale = mean
    absolute deviation (nn_dynamics.py:64-71); residual dims whose scale is < 1e-8 are forced to 0."""

    def __init__(
        self, *, n_models: int, obs_dim: int, act_dim: int, hidden: list[int], seeds: list[int], **stats: Any
    ) -> None:
        super().__init__()
        self.kwargs = {"n_models": n_models, "obs_dim": obs_dim, "act_dim": act_dim, "hidden": list(hidden)}
        self.kwargs["seeds"] = list(seeds)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.net = StackedMLP(n_models, [obs_dim + act_dim, *hidden, obs_dim], seeds)
        for name, dim in (("s", obs_dim), ("a", act_dim), ("out", obs_dim)):
            shift = stats.get(f"{name}_shift", np.zeros(dim))
            scale = stats.get(f"{name}_scale", np.ones(dim))
            self.register_buffer(f"{name}_shift", torch.tensor(np.asarray(shift, np.float32)))
            self.register_buffer(f"{name}_scale", torch.tensor(np.asarray(scale, np.float32)))
        self.register_buffer("mask", (self.out_scale >= EPS).float())
        self.report: dict[str, Any] = {}  # what fit_dynamics measured

    def inputs(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return torch.cat(
            [(s - self.s_shift) / (self.s_scale + EPS), (a - self.a_shift) / (self.a_scale + EPS)], -1
        )

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """The normalised residual, what the net is trained on."""
        return self.net(self.inputs(s, a))

    def unnormalise(self, y: torch.Tensor) -> torch.Tensor:
        return (y * (self.out_scale + EPS) + self.out_shift) * self.mask

    def residual(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """f(s, a) = Δs in raw units (CCIL's `WorldModel.f`)."""
        return self.unnormalise(self(s, a))

    def predict(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return s + self.residual(s, a)

    def jacobian(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """∂f/∂s (N, B, obs, obs) and ∂f/∂a (N, B, obs, act) of the raw residual."""
        j = self.net.jacobian(self.inputs(s, a))
        j = j * ((self.out_scale + EPS) * self.mask)[:, None]
        j_s = j[..., : self.obs_dim] / (self.s_scale + EPS)
        return j_s, j[..., self.obs_dim :] / (self.a_scale + EPS)

    def target(self, s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """The normalised residual of observed transitions (nn_dynamics.py:97)."""
        return (s_next - s - self.out_shift) / (self.out_scale + EPS)

    def check_dims(self, obs_dim: int, act_dim: int, seeds: list[int], where: str) -> None:
        """Stop when the model was built for other data, or for other seeds than the policies it serves."""
        have = (self.obs_dim, self.act_dim, self.kwargs["seeds"])
        if have != (obs_dim, act_dim, list(seeds)):
            raise RailError(
                f"{where}: the dynamics model has obs_dim, act_dim, seeds = {have}, the data and policies have "
                f"{(obs_dim, act_dim, list(seeds))} (train it on this data set for these seeds)"
            )


def select_dynamics(model: DynamicsModel, k: int) -> DynamicsModel:
    """Model k of a stack, as a stack of one (its own copy: an online learner trains it in place)."""
    kwargs = model.kwargs | {"n_models": 1, "seeds": [model.kwargs["seeds"][k]]}
    stats = {name: buffer.numpy() for name, buffer in model.named_buffers() if name != "mask"}
    one = DynamicsModel(**kwargs, **stats)
    with torch.no_grad():
        for dst, src in zip(one.net.parameters(), model.net.parameters(), strict=True):
            dst.copy_(src[k : k + 1])
    one.report = model.report
    return one


def save_dynamics(path: Path, model: DynamicsModel, extra: dict[str, Any]) -> None:
    """The model with its constructor arguments, what `fit_dynamics` measured and `extra` (e.g. the data's
    fingerprint)."""
    save_model(path, model, {**extra, "report": model.report})


def load_dynamics(path: Path, *, obs_dim: int, act_dim: int, seeds: list[int]) -> DynamicsModel:
    """A saved model, which must fit the data (dims) and the policies it serves (one model per seed, in order);
    `extra` holds what `save_dynamics` was given."""
    payload = read_model(path)
    if payload["class"] != "DynamicsModel":
        raise RailError(f"{path}: holds a {payload['class']}, not a dynamics model (rerun `dvc repro`)")
    model = DynamicsModel(**payload["kwargs"])
    model.check_dims(obs_dim, act_dim, seeds, str(path))
    model.load_state_dict(payload["state"])
    model.extra = payload["extra"]
    model.report = model.extra.pop("report")
    return model


def normalisation(s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> dict[str, np.ndarray]:
    """CCIL's shift (mean) and scale (mean absolute deviation) of s, a and s' − s (nn_dynamics.py:64-71)."""
    out: dict[str, np.ndarray] = {}
    for name, x in (("s", s), ("a", a), ("out", s_next - s)):
        x = np.asarray(x, np.float64)
        out[f"{name}_shift"] = x.mean(0)
        out[f"{name}_scale"] = np.abs(x - x.mean(0)).mean(0)
    return out


def dynamics_rows(data: OfflineData, train_mask: np.ndarray, settings: DynamicsSettings) -> np.ndarray:
    """Indices of the transitions the model learns from (`train_mask`: the rows outside the held-out episodes)."""
    return np.flatnonzero(train_mask & (data.is_expert if settings.data == "expert" else True))


def check_transitions(data: OfflineData, rows: np.ndarray, where: str) -> None:
    """Stop where a transition could cross an episode end: an end flag inside an episode, an episode whose last
    row has no end flag, or a next observation that is not the next row's observation."""
    nxt = np.minimum(rows + 1, len(data) - 1)
    goes_on = (rows + 1 < len(data)) & (data.episode[nxt] == data.episode[rows])
    ended = data.terminated[rows] | data.truncated[rows]
    follows = np.all(np.isclose(data.next_obs[rows], data.obs[nxt], rtol=1e-5, atol=1e-5), axis=1)
    problems = (
        (goes_on & ended, "has an end flag, yet its episode goes on in the next row"),
        (~goes_on & ~ended, "ends its episode without a terminated/truncated flag"),
        (goes_on & ~ended & ~follows, "has a next_obs that is not the next row's obs (rows out of order?)"),
    )
    for bad, what in problems:
        if bad.any():
            r = int(rows[np.argmax(bad)])
            raise RailError(
                f"{where}: {data.folder} tier {data.tiers[data.tier[r]]}, row {r} (episode {data.episode[r]}) "
                f"{what}: {int(bad.sum())} such row(s); a transition would cross an episode boundary "
                "(rebuild the data set with `rail demos`)"
            )


def fit_dynamics(
    train: TrainingSet, settings: DynamicsSettings, *, seeds: list[int], desc: str, anneal: bool = False
) -> DynamicsModel:
    """One dynamics model per seed, trained at once on the transitions `dynamics_rows` picks; model k depends
    on seed k, the data and the settings only (not on the other seeds of the stack). CCIL keeps its lr
    constant; `anneal` takes it down a cosine to 0 over the run instead (the Kalman estimator's model)."""
    data = train.data
    rows = dynamics_rows(data, train.train, settings)
    if len(rows) == 0:
        raise RailError(f"{desc}: no transitions to train the dynamics model on")
    check_transitions(data, rows, desc)
    s, a, s_next = data.obs[rows], data.action[rows], data.next_obs[rows]
    model = DynamicsModel(
        n_models=len(seeds),
        obs_dim=s.shape[1],
        act_dim=a.shape[1],
        hidden=settings.hidden,
        seeds=seeds,
        **normalisation(s, a, s_next),
    )
    log = _Trainer(model, settings, seeds, desc, anneal).run(*(torch.as_tensor(x) for x in (s, a, s_next)))
    held = dynamics_rows(data, ~train.train, settings)
    model.report = {
        "rows": len(rows),
        "log": log,
        "train_error": prediction_error(model, s, a, s_next).tolist(),
        "heldout_error": prediction_error(
            model, data.obs[held], data.action[held], data.next_obs[held]
        ).tolist(),
    }
    return model


@torch.no_grad()
def prediction_error(model: DynamicsModel, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> np.ndarray:
    """Mean ‖predict(s, a) − s'‖ per model in raw units (CCIL's eval_prediction_error, nn_dynamics.py:125-139)."""
    n, total = model.net.n_models, torch.zeros(model.net.n_models, dtype=torch.float64)
    for i in range(0, len(s), 4096):
        si, ai, spi = (torch.as_tensor(x[i : i + 4096]) for x in (s, a, s_next))
        total += (model.predict(si.expand(n, -1, -1), ai.expand(n, -1, -1)) - spi).norm(dim=-1).sum(-1)
    return (total / max(len(s), 1)).numpy()


class _Trainer:
    """CCIL's fit_model (nn_dynamics.py:376-423) for a stack: each seed its own shuffle per epoch, Adam with L2."""

    def __init__(
        self, model: DynamicsModel, settings: DynamicsSettings, seeds: list[int], desc: str, anneal: bool
    ) -> None:
        self.model, self.settings, self.desc, self.anneal = model, settings, desc, anneal
        self.generators = [torch.Generator().manual_seed(s) for s in seeds]
        self.slack = None
        params = list(model.net.parameters())
        if settings.lipschitz == "slack":  # a second net λ(s, a) on raw inputs (nn_dynamics.py:35-38)
            self.slack = StackedMLP(
                len(seeds),
                [model.obs_dim + model.act_dim, *settings.hidden, 1],
                [s + SLACK_SEED_OFFSET for s in seeds],
            )
            params += list(self.slack.parameters())
        self.optimiser = torch.optim.Adam(
            params, lr=settings.lr, weight_decay=settings.weight_decay, fused=True
        )
        self.spectral = (
            _SpectralNorm(model.net, settings.lipschitz_constraint, self.generators)
            if settings.lipschitz == "spectral_normalization"
            else None
        )

    def run(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> list[dict[str, float]]:
        n, rows = self.model.net.n_models, len(s)
        batch = min(self.settings.batch_size, rows)  # CCIL would take no step on fewer rows than a batch
        steps = rows // batch
        y = self.model.target(s, s_next)
        cosine = torch.optim.lr_scheduler.CosineAnnealingLR
        schedule = cosine(self.optimiser, self.settings.epochs * steps) if self.anneal else None
        log: list[dict[str, float]] = []
        for epoch in tqdm(
            range(1, self.settings.epochs + 1), desc=f"{self.desc} dynamics", leave=False, mininterval=2.0
        ):
            perm = torch.stack([torch.randperm(rows, generator=g) for g in self.generators])
            total = torch.zeros(n)
            for k in range(steps):
                idx = perm[:, k * batch : (k + 1) * batch]
                loss = self.step(s[idx], a[idx], y[idx])
                if schedule is not None:
                    schedule.step()
                total += loss
            mean = total / steps
            if not torch.isfinite(mean).all():
                raise RailError(
                    f"{self.desc}: the dynamics loss became NaN/inf in epoch {epoch} (lower its lr)"
                )
            if epoch % self.settings.log_every == 0 or epoch == self.settings.epochs:
                log.append({"epoch": epoch, "loss": float(mean.mean()), "loss_max": float(mean.max())})
        if self.spectral is not None:
            self.spectral.bake()
        return log

    def step(self, s: torch.Tensor, a: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        weights = self.spectral.weights(power_iteration=True) if self.spectral is not None else None
        y_hat = self.forward(s, a, weights)
        kind = self.settings.lipschitz
        if kind == "slack":
            loss = self.slack_loss(s, a, y_hat, y)
        else:
            loss = ((y_hat - y) ** 2).mean((1, 2))  # F.mse_loss per model
            if kind == "soft_sampling":
                loss = loss + self.soft_sampling_penalty(s, a, y_hat)
        self.optimiser.zero_grad(set_to_none=True)
        loss.sum().backward()
        self.optimiser.step()
        return loss.detach()

    def forward(self, s: torch.Tensor, a: torch.Tensor, weights: list[torch.Tensor] | None) -> torch.Tensor:
        if weights is None:
            return self.model(s, a)
        params = {f"weights.{i}": w for i, w in enumerate(weights)}
        return torch.func.functional_call(self.model.net, params, (self.model.inputs(s, a),))

    def soft_sampling_penalty(self, s: torch.Tensor, a: torch.Tensor, y_hat: torch.Tensor) -> torch.Tensor:
        """w · mean ReLU(‖ŝ'(s + δs, a + δa) − ŝ'(s, a)‖ − L‖(δs, δa)‖), δ ~ N(0, eps²): the local Lipschitz
        bound of the next-state map CCIL's sample_estimate_lipschitz intends (nn_dynamics.py:175-203; it
        compares the normalised residual with the raw next state, and bounds by the unscaled noise)."""
        st, k = self.settings, self.settings.soft_n_samples
        b, ds = s.shape[1:]
        noise = (
            torch.stack([torch.randn(b * k, ds + a.shape[-1], generator=g) for g in self.generators])
            * st.soft_sampling_eps
        )
        s_rep, a_rep = s.repeat_interleave(k, 1), a.repeat_interleave(k, 1)
        here = s_rep + self.model.unnormalise(y_hat.repeat_interleave(k, 1))
        there = self.model.predict(s_rep + noise[..., :ds], a_rep + noise[..., ds:])
        gap = (there - here).norm(dim=-1) - st.lipschitz_constraint * noise.norm(dim=-1)
        return st.soft_penalty_weight * torch.relu(gap).mean(-1)

    def slack_loss(
        self, s: torch.Tensor, a: torch.Tensor, y_hat: torch.Tensor, y: torch.Tensor
    ) -> torch.Tensor:
        """mean ‖σ(λ(s, a)) · (ŷ − y)²‖ − w · mean σ(λ) (nn_dynamics.py:223-239): the model may give up on rows
        it cannot fit, at a price."""
        slack = torch.sigmoid(self.slack(torch.cat([s, a], -1)))
        weighted = (slack * (y_hat - y) ** 2).norm(dim=-1).mean(-1)
        return weighted - self.settings.slack_weight * slack.mean((1, 2))


class _SpectralNorm:
    """W / max(σ(W)/L, 1) per layer and seed, σ = uᵀWv by one power iteration per step with persistent u, v
    (CCIL's spectral_norm.py:48-98, applied to every layer of the dynamics net, nn_dynamics.py:29-30)."""

    def __init__(self, net: StackedMLP, bound: float, generators: list[torch.Generator]) -> None:
        self.net, self.bound = net, bound

        def unit(dim: int) -> torch.Tensor:
            return F.normalize(torch.stack([torch.randn(dim, generator=g) for g in generators]), dim=-1)

        self.u = [unit(w.shape[2]) for w in net.weights]  # (N, out): our w is nn.Linear's weight transposed
        self.v = [unit(w.shape[1]) for w in net.weights]  # (N, in)

    def weights(self, *, power_iteration: bool) -> list[torch.Tensor]:
        out = []
        for i, w in enumerate(self.net.weights):
            if power_iteration:
                with torch.no_grad():
                    self.v[i] = F.normalize(torch.einsum("nio,no->ni", w, self.u[i]), dim=-1)
                    self.u[i] = F.normalize(torch.einsum("nio,ni->no", w, self.v[i]), dim=-1)
            sigma = torch.einsum("ni,nio,no->n", self.v[i], w, self.u[i])  # differentiable in w, as in CCIL
            out.append(w / torch.clamp(sigma / self.bound, min=1.0)[:, None, None])
        return out

    def bake(self) -> None:
        """Write the normalised weights into the net (CCIL's eval-mode weights): then it is a plain MLP."""
        with torch.no_grad():
            for w, normalised in zip(self.net.weights, self.weights(power_iteration=False), strict=True):
                w.copy_(normalised)
