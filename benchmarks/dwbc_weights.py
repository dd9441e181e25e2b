"""Probe (issue 13): where DWBC's policy weight goes, per supplementary tier, and whether that explains a seed's
score. Trains one of the paper grid's DWBC seed blocks exactly as `rail paper` does (same cell, same data,
evaluated under the protocol), keeps its discriminator, and reports per seed: the scores, d and the policy
weight on D_E, on each tier of D_O and on D_O's episodes by their score (training rows; the final policy's
log π as the discriminator's input). The models go to `--out`.pt.

    .venv/bin/python benchmarks/dwbc_weights.py [--env Walker2d-v5] [--block 0] [--set NAME=VALUE ...]
        [--drop-supp-scoring-above SCORE]

`--set` overrides one of DWBC's settings (`methods.dwbc` in params.yaml), e.g. `--set d_update_every=6` (the
reference's 5 000 discriminator updates within the project's 30k steps) or `--set lr=5e-4 --set weight_decay=0`
(the other methods' optimiser); see docs/baselines/dwbc.md. `--drop-supp-scoring-above` leaves D_O's episodes
scoring at least SCORE out of training. Writes `--out` (JSON).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

import rail.methods.offline.dwbc as dwbc
from rail.config import load_params
from rail.data.dataset import read_dataset
from rail.envs import d4rl_score
from rail.grid import tasks
from rail.grid.spec import load_paper, paper_cells

SCORE_BANDS = [-np.inf, 25, 50, 75, np.inf]  # D4RL score bands of D_O's episodes (0 random, 100 expert)


def grid_cell(env_id: str, block: int, overrides: dict[str, Any], smoke: bool) -> Any:
    paper, params = load_paper("paper.yaml"), load_params()
    cells = [c for c in paper_cells(paper, params) if c.kind == "offline" and c.method == "dwbc"]
    cells = [c for c in cells if c.data.env_id == env_id and c.data.name == ""]
    cell = cells[block]
    if overrides:
        method = {**cell.settings.get("method", {}), **overrides}
        cell = dataclasses.replace(cell, settings={**cell.settings, "method": method})
    if smoke:  # a quick check of this script: a few steps, one evaluation episode
        policy = {**cell.settings["policy"], "steps": 200, "log_every": 100}
        evaluate = {**cell.settings["evaluate"], "episodes": 1, "sigmas": [0.0]}
        cell = dataclasses.replace(cell, settings={**cell.settings, "policy": policy, "evaluate": evaluate})
    return cell


def episode_scores(data: Any) -> np.ndarray:
    """Each row's episode D4RL score, from the tiers' rewards (read in load_offline's order)."""
    reward = np.concatenate([read_dataset(data.folder, tier)[0].reward for tier in data.tiers])
    returns = np.bincount(data.episode, weights=reward)
    return d4rl_score(data.env_id, returns)[data.episode]


def setting(text: str) -> tuple[str, Any]:
    """NAME=VALUE of `--set`: the value a number where it reads as one (YAML 1.1 reads 5e-4 as a string),
    else YAML (true, a list)."""
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--set {text!r}: expected NAME=VALUE, e.g. lr=5e-4")
    for number in (int, float):
        try:
            return name, number(value)
        except ValueError:
            pass
    return name, yaml.safe_load(value)


def drop_supplementary(train: Any, min_score: float) -> tuple[Any, int]:
    """The training set with D_O's rows of episodes scoring >= min_score left out (marked held out), and
    how many rows that is."""
    data = train.data
    drop = ~data.is_expert & (episode_scores(data) >= min_score) & train.train
    density = dataclasses.replace(train.density, holdout=train.density.holdout | drop)
    return dataclasses.replace(train, density=density), int(drop.sum())


def row_weights(train: Any, policy: Any, disc: dwbc.PUDiscriminator, s: dwbc.Settings) -> tuple:
    """d and L_π's weight of every training row, per seed (N, rows); a D_O row's weight counts 1/|D_O| of
    the D_O mean and a D_E row's 1/|D_E| of the D_E mean, as L_π averages each side over its own batch."""
    data, rows = train.data, np.flatnonzero(train.train)
    expert = data.is_expert[rows]
    with torch.no_grad():
        obs = torch.as_tensor(data.obs[rows]).expand(disc.sa.n_models, -1, -1)
        act = torch.as_tensor(data.action[rows]).expand(disc.sa.n_models, -1, -1)
        lp = dwbc.log_pi_dims(policy, obs, act)
        d = disc(policy.z(obs), act, dwbc.rescale_log_pi(lp, s.log_pi_min, s.log_pi_max))
        w_e, w_o = dwbc.policy_weights(d, d, alpha=s.alpha, eta=s.eta, accept_d=s.accept_d)
    w = torch.where(torch.as_tensor(expert), w_e / expert.sum(), w_o / (~expert).sum())
    return rows, d.numpy(), w.numpy(), (w_o == 0).numpy()


def group_report(train: Any, policy: Any, disc: dwbc.PUDiscriminator, s: dwbc.Settings) -> dict:
    """Per seed, for each tier and each band of D_O's episode scores: mean d, the share of rows weighted 0,
    and the share of L_π's total weight."""
    rows, d, w, zero = row_weights(train, policy, disc, s)
    data = train.data
    tier, score = data.tier[rows], episode_scores(data)[rows]
    groups = {name: tier == t for t, name in enumerate(data.tiers)}
    for lo, hi in itertools.pairwise(SCORE_BANDS):
        groups[f"D_O episodes scoring [{lo}, {hi})"] = (tier > 0) & (score >= lo) & (score < hi)
    total = w.sum(-1)
    return {
        name: {
            "rows": int(mask.sum()),
            "d": d[:, mask].mean(-1).tolist(),
            "zero": zero[:, mask].mean(-1).tolist(),
            "weight_share": (w[:, mask].sum(-1) / total).tolist(),
        }
        for name, mask in groups.items()
        if mask.any()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Walker2d-v5")
    parser.add_argument("--block", type=int, default=0, help="the cell's seed block (0: seeds 0-4)")
    parser.add_argument("--set", type=setting, action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--drop-supp-scoring-above", type=float, default=None, metavar="SCORE")
    parser.add_argument("--smoke", action="store_true", help="200 steps, 1 episode: checks the script")
    parser.add_argument("--cache", default="data/grid")
    parser.add_argument("--out", default="/tmp/dwbc_weights.json")
    args = parser.parse_args()
    cell = grid_cell(args.env, args.block, dict(args.set), args.smoke)
    captured: list[dwbc.PUDiscriminator] = []
    original = dwbc.PUDiscriminator

    class Kept(original):  # the discriminator fit builds, kept for the report
        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k)
            captured.append(self)

    dwbc.PUDiscriminator = Kept
    torch.set_num_threads(1)
    train, dropped = tasks.prepare(cell.data, args.cache).carry, 0
    if args.drop_supp_scoring_above is not None:
        train, dropped = drop_supplementary(train, args.drop_supp_scoring_above)
    prepared = tasks.Timed(tasks.Output(None, train), 0.0, "")
    result = tasks.offline(cell, prepared)
    policy = result.carry.policy
    evaluation = result.stored["evaluation"]
    scores = {
        f"{space} {sigma}": np.mean(v["scores"], -1).round(1).tolist()
        for space, by in evaluation.items()
        for sigma, v in by.items()
    }
    report = {"cell": cell.label, "seeds": list(cell.seeds), "settings": cell.settings.get("method", {})}
    report |= {
        "dropped_supp_rows": dropped,
        "final": result.stored["final"],
        "scores": scores,
        "groups": group_report(train, policy, captured[-1], tasks._options(cell) or dwbc.Settings()),
    }
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
    torch.save({"policy": policy.state_dict(), "discriminator": captured[-1].state_dict()}, f"{args.out}.pt")
    print(json.dumps(report["groups"], indent=1))
    print(scores)


if __name__ == "__main__":
    main()
