"""The offline phase's first step (SPEC, offline 1–2): densities, helper policies and the target η̂.

log p_X(s, a) = log π̃_X(a|s) + log p_X^GMM(s), X ∈ {E, S}; η̂ = sigmoid(log p_E − log p_S), always in log space.
Everything is kept per D_O row, in the row order of `load_offline`, so that later stages index it directly.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from rail.config import DensityConfig
from rail.data.offline import OfflineData, holdout_mask
from rail.errors import RailError
from rail.io import atomic_path
from rail.methods.bc import BCSettings, train_bc
from rail.methods.losses import eta_hat
from rail.models.density import GMMDensity, InclusionTable, fit_gmm, zscore_stats
from rail.models.nets import GaussianPolicy

HELPER_HIDDEN = [256] * 5


@dataclass(frozen=True)
class DensityModel:
    """What the `density` stage saves (`density.npz`), one entry per D_O row where it has M rows."""

    fingerprint: str  # of the demos it was built from
    obs_mean: np.ndarray
    obs_std: np.ndarray
    holdout: np.ndarray  # (M,) bool
    log_p_state_expert: np.ndarray  # (M,) log p_E^GMM(s)
    log_p_state_supp: np.ndarray
    log_pi_expert: np.ndarray  # (M,) log π̃_E(a|s)
    log_pi_supp: np.ndarray
    gmm_expert: GMMDensity
    gmm_supp: GMMDensity
    table_expert: InclusionTable
    table_supp: InclusionTable

    @property
    def log_ratio(self) -> np.ndarray:
        """log p_E(s, a) − log p_S(s, a), float64."""
        return (self.log_pi_expert + self.log_p_state_expert) - (self.log_pi_supp + self.log_p_state_supp)

    @property
    def eta(self) -> np.ndarray:
        return eta_hat(self.log_pi_expert + self.log_p_state_expert, self.log_pi_supp + self.log_p_state_supp)

    def check(self, data: OfflineData, path: Path) -> None:
        if self.fingerprint != data.fingerprint or len(self.holdout) != len(data):
            raise RailError(
                f"{path}: built from other demonstrations than data/demos now holds (stale); "
                "rerun `dvc repro` (or `rail density`)"
            )

    def save(self, path: Path) -> None:
        arrays: dict[str, np.ndarray] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, GMMDensity):
                arrays |= {f"{f.name}.{g.name}": getattr(value, g.name) for g in fields(value)}
            elif isinstance(value, InclusionTable):
                arrays |= {
                    f"{f.name}.sorted_log_density": value.sorted_log_density,
                    f"{f.name}.alpha": np.array(value.alpha),
                }
            else:
                arrays[f.name] = np.asarray(value)
        with atomic_path(path) as tmp, tmp.open("wb") as fh:
            np.savez(fh, **arrays)

    @staticmethod
    def load(path: Path) -> DensityModel:
        try:
            z = np.load(path)
        except FileNotFoundError:
            raise RailError(f"{path}: not found; run the density stage first (`dvc repro density`)") from None
        except Exception as exc:
            raise RailError(f"{path}: not a density file ({type(exc).__name__}: {exc})") from None
        values = {}
        for f in fields(DensityModel):
            if f.name.startswith("gmm_"):
                values[f.name] = GMMDensity(*(z[f"{f.name}.{g.name}"] for g in fields(GMMDensity)))
            elif f.name.startswith("table_"):
                values[f.name] = InclusionTable(
                    z[f"{f.name}.sorted_log_density"], float(z[f"{f.name}.alpha"])
                )
            elif f.name == "fingerprint":
                values[f.name] = str(z[f.name])
            else:
                values[f.name] = z[f.name]
        return DensityModel(**values)


def train_helper(
    obs: np.ndarray,
    action: np.ndarray,
    cfg: DensityConfig,
    mean: np.ndarray,
    std: np.ndarray,
    seed: int,
    name: str,
) -> tuple[GaussianPolicy, list[dict[str, float]]]:
    """π̃_X: plain BC (Gaussian NLL) of the policy architecture on X only."""
    policy = GaussianPolicy(
        n_models=1,
        obs_dim=obs.shape[1],
        act_dim=action.shape[1],
        hidden=HELPER_HIDDEN,
        seeds=[seed],
        obs_mean=mean,
        obs_std=std,
        log_std_min=cfg.helper_log_std_min,
        log_std_max=2.0,
    )
    settings = BCSettings(steps=cfg.helper_steps, batch_size=64, lr=5e-4, weighting="sample")
    log = train_bc(policy, obs, action, weights=None, settings=settings, seed=seed, desc=f"helper {name}")
    return policy, log


@torch.no_grad()
def policy_log_prob(
    policy: GaussianPolicy, obs: np.ndarray, action: np.ndarray, chunk: int = 65536
) -> np.ndarray:
    """log π(a|s) of model 0 on every row, float64."""
    out = [
        policy.log_prob(
            torch.as_tensor(obs[i : i + chunk])[None], torch.as_tensor(action[i : i + chunk])[None]
        )[0]
        for i in range(0, len(obs), chunk)
    ]
    return torch.cat(out).double().numpy()


def build_density(
    data: OfflineData, cfg: DensityConfig
) -> tuple[DensityModel, dict[str, GaussianPolicy], dict]:
    held = holdout_mask(data, cfg.holdout_fraction, cfg.seed)
    mean, std = zscore_stats(data.obs)
    z = (data.obs - mean) / std
    rng = np.random.default_rng(cfg.seed)
    parts = {"expert": data.is_expert, "supp": ~data.is_expert}
    gmms, helpers, report = {}, {}, {}
    log_state, log_pi, tables = {}, {}, {}
    for name, mask in parts.items():
        train_rows = np.flatnonzero(mask & ~held)
        fit_rows = rng.choice(train_rows, size=min(len(train_rows), cfg.max_fit_states), replace=False)
        gmms[name], gmm_report = fit_gmm(
            z[fit_rows],
            components=cfg.components,
            seed=cfg.seed,
            reg_covar=cfg.reg_covar,
            name=f"the {name} states",
        )
        log_state[name] = gmms[name].log_density(z)
        tables[name] = InclusionTable(np.sort(log_state[name][mask & held]), cfg.inclusion_alpha)
        helpers[name], helper_log = train_helper(
            data.obs[train_rows], data.action[train_rows], cfg, mean, std, cfg.seed, name
        )
        log_pi[name] = policy_log_prob(helpers[name], data.obs, data.action)
        report[name] = {
            "gmm": gmm_report,
            "train_rows": len(train_rows),
            "held_out_rows": int((mask & held).sum()),
            "helper_final_nll": helper_log[-1]["loss"],
        }
    model = DensityModel(
        fingerprint=data.fingerprint,
        obs_mean=mean,
        obs_std=std,
        holdout=held,
        log_p_state_expert=log_state["expert"],
        log_p_state_supp=log_state["supp"],
        log_pi_expert=log_pi["expert"],
        log_pi_supp=log_pi["supp"],
        gmm_expert=gmms["expert"],
        gmm_supp=gmms["supp"],
        table_expert=tables["expert"],
        table_supp=tables["supp"],
    )
    return model, helpers, report | {"eta": eta_report(model, data)}


def eta_report(model: DensityModel, data: OfflineData) -> dict[str, float]:
    """How informative η̂ is: saturation (the SPEC's pitfall) and its mean on each side."""
    eta = model.eta
    return {
        "fraction_below_1e-3": float((eta < 1e-3).mean()),
        "fraction_exactly_0": float((eta == 0).mean()),
        "mean_on_expert": float(eta[data.is_expert].mean()),
        "mean_on_supp": float(eta[~data.is_expert].mean()),
        "median": float(np.median(eta)),
    }
