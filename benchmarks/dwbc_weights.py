"""Probe (issue 13): where DWBC's policy weight goes, per supplementary tier, and whether that explains a seed's
score. Trains one of the paper grid's DWBC seed blocks exactly as `rail paper` does (same cell, same data,
evaluated under the protocol), keeps its discriminator, and reports per seed: the σ = 0 score, d and the policy
weight on D_E and on each tier of D_O (the training rows, the final policy's log π as the discriminator's input).

    .venv/bin/python benchmarks/dwbc_weights.py [--env Walker2d-v5] [--block 0] [--d-update-every N]

`--d-update-every` overrides DWBC's discriminator interval (100, the reference's; 6 gives the reference's 5 000
discriminator updates within the project's 30k steps, see docs/baselines/dwbc.md). Writes `--out` (JSON).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

import rail.methods.offline.dwbc as dwbc
from rail.config import load_params
from rail.grid import tasks
from rail.grid.spec import load_paper, paper_cells


def grid_cell(env_id: str, block: int, d_update_every: int | None, smoke: bool) -> Any:
    paper, params = load_paper("paper.yaml"), load_params()
    cells = [c for c in paper_cells(paper, params) if c.kind == "offline" and c.method == "dwbc"]
    cells = [c for c in cells if c.data.env_id == env_id and c.data.name == ""]
    cell = cells[block]
    if d_update_every is not None:
        method = {**cell.settings.get("method", {}), "d_update_every": d_update_every}
        cell = dataclasses.replace(cell, settings={**cell.settings, "method": method})
    if smoke:  # a quick check of this script: a few steps, one evaluation episode
        policy = {**cell.settings["policy"], "steps": 200, "log_every": 100}
        evaluate = {**cell.settings["evaluate"], "episodes": 1, "sigmas": [0.0]}
        cell = dataclasses.replace(cell, settings={**cell.settings, "policy": policy, "evaluate": evaluate})
    return cell


def tier_report(train: Any, policy: Any, disc: dwbc.PUDiscriminator, s: dwbc.Settings) -> dict:
    """Per seed and tier (expert = D_E): mean d, the share of rows weighted 0, and the share of L_π's weight."""
    data, rows = train.data, train.train
    out: dict[str, dict[str, list[float]]] = {}
    weights = {}
    with torch.no_grad():
        for t, name in enumerate(data.tiers):
            idx = np.flatnonzero(rows & (data.tier == t))
            obs = torch.as_tensor(data.obs[idx]).expand(disc.sa.n_models, -1, -1)
            act = torch.as_tensor(data.action[idx]).expand(disc.sa.n_models, -1, -1)
            lp = dwbc.log_pi_dims(policy, obs, act)
            d = disc(policy.z(obs), act, dwbc.rescale_log_pi(lp, s.log_pi_min, s.log_pi_max))
            w_e, w_o = dwbc.policy_weights(d, d, alpha=s.alpha, eta=s.eta, accept_d=s.accept_d)
            # L_π averages each side over its own batch: a D_O row's weight counts 1/|D_O| of the D_O mean
            w = w_e / len(idx) if t == 0 else w_o / int((rows & ~data.is_expert).sum())
            weights[name] = w.sum(-1)
            out[name] = {"d": d.mean(-1).tolist(), "zero": (w_o == 0).float().mean(-1).tolist()}
    total = sum(weights.values())
    for name, w in weights.items():
        out[name]["weight_share"] = (w / total).tolist()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Walker2d-v5")
    parser.add_argument("--block", type=int, default=0, help="the cell's seed block (0: seeds 0-4)")
    parser.add_argument("--d-update-every", type=int, default=None)
    parser.add_argument("--smoke", action="store_true", help="200 steps, 1 episode: checks the script")
    parser.add_argument("--cache", default="data/grid")
    parser.add_argument("--out", default="/tmp/dwbc_weights.json")
    args = parser.parse_args()
    cell = grid_cell(args.env, args.block, args.d_update_every, args.smoke)
    captured: list[dwbc.PUDiscriminator] = []
    original = dwbc.PUDiscriminator

    class Kept(original):  # the discriminator fit builds, kept for the report
        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k)
            captured.append(self)

    dwbc.PUDiscriminator = Kept
    torch.set_num_threads(1)
    prepared = tasks.Timed(tasks.prepare(cell.data, args.cache), 0.0, "")
    result = tasks.offline(cell, prepared)
    train, policy = prepared.value.carry, result.carry.policy
    evaluation = result.stored["evaluation"]
    scores = {
        f"{space} {sigma}": np.mean(v["scores"], -1).round(1).tolist()
        for space, by in evaluation.items()
        for sigma, v in by.items()
    }
    report = {"cell": cell.label, "seeds": list(cell.seeds), "settings": cell.settings.get("method", {})}
    report |= {
        "final": result.stored["final"],
        "scores": scores,
        "tiers": tier_report(train, policy, captured[-1], tasks._options(cell) or dwbc.Settings()),
    }
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(report["tiers"], indent=1))
    print(scores)


if __name__ == "__main__":
    main()
