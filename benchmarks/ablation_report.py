"""Gather the offline ablations (`benchmarks/ablate.py` runs in `ablations/`) into `reports/ablations.md`.

    .venv/bin/python benchmarks/ablation_report.py [--out reports/ablations.md]

Each variant is compared with `bc-expert` trained on the same seeds for the same number of updates (found
among the main pipeline and the variants), seed by seed: Δ = mean over seeds of (method − bc-expert), ± one
standard error. What a variant changed is read from its params.yaml against the main one.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
ENV = "Hopper-v5"
SIGMAS = ("0.0", "0.05", "0.1", "0.2")
# variant folder under ablations/ -> the question it answers ("." is the main pipeline)
VARIANTS = {
    ".": "the default pipeline (3 seeds, 30k updates)",
    "seeds10": "seed noise: 10 seeds",
    "seeds10-options": "the two weighting options at 10 seeds",
    "steps100k": "training length: 100k updates",
    "steps100k-capped": "training length, capped",
    "steps100k-filter": "training length, filter",
    "seeds10-100k-bc": "training length at 10 seeds, bc-expert",
    "seeds10-100k-filter": "training length at 10 seeds, filter",
    "disc-steps5k": "discriminator over-fitting: 5k instead of 20k steps",
    "seeds10-disc5k": "discriminator over-fitting at 10 seeds",
    "disc-supp-ratio": "the other [decision] for c in L_disc: the clipped density ratio p_S/p_E",
    "helper-floor-2": "η̂ saturation: helper log σ floor −2 instead of −5",
    "gmm-k2": "GMM K = 2",
    "gmm-k32": "GMM K = 32",
    "seeds10-k32": "GMM K = 32 at 10 seeds",
    "seeds10-k32-filter": "GMM K = 32 with the filter option, 10 seeds",
    "seeds10-bf16": "policy.precision = bfloat16 at 10 seeds (speed option)",
    "filter-d0.2": "filter threshold d > 0.2",
    "filter-d0.8": "filter threshold d > 0.8",
    "coverage-no-me": "coverage: no medium-expert tier (no expert-quality supplementary rows)",
}
IGNORED_KEYS = {"policy.methods", "discriminator.methods", "demos.zoo.agents_dir"}
IGNORED_GROUPS = {"online", "kappa_sweep"}


@dataclass(frozen=True)
class Run:
    variant: str
    method: str
    seeds: tuple[int, ...]
    steps: int
    data_key: str  # runs are comparable when their demos params and precision agree
    scores: dict[str, dict[str, np.ndarray]]  # noise space -> sigma -> per-seed mean score


def flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(node, dict):
        return {prefix: node}
    out: dict[str, Any] = {}
    for key, value in node.items():
        out.update(flatten(value, f"{prefix}.{key}" if prefix else key))
    return out


def changes(params: dict[str, Any], main: dict[str, Any]) -> str:
    ours, theirs = flatten(params), flatten(main)
    diff = [
        f"`{k}={ours.get(k)}`"
        for k in sorted(ours)
        if k in ours  # a key the variant lacks did not exist when it ran
        and ours[k] != theirs.get(k)
        and k not in IGNORED_KEYS
        and k.split(".")[0] not in IGNORED_GROUPS
        and not k.startswith("demos.train")
    ]
    return ", ".join(diff) or "—"


def load_runs(folder: Path, variant: str) -> list[Run]:
    params = yaml.safe_load((folder / "params.yaml").read_text())
    runs = []
    for path in sorted((folder / "data" / "evaluation" / ENV).glob("*.json")):
        results = json.loads(path.read_text())["results"]
        runs.append(
            Run(
                variant=variant,
                method=path.stem,
                seeds=tuple(params["seeds"]),
                steps=int(params["policy"]["steps"]),
                data_key=json.dumps(
                    [
                        params["demos"]["supplementary_transitions"],
                        params["policy"].get("precision", "float32"),
                    ],
                    sort_keys=True,
                ),
                scores={
                    space: {
                        s.removeprefix("sigma="): np.asarray(v["scores"]).mean(axis=1)
                        for s, v in cells.items()
                    }
                    for space, cells in results.items()
                },
            )
        )
    return runs


def mean_se(x: np.ndarray) -> str:
    se = x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else float("nan")
    return f"{x.mean():.1f} ± {se:.1f}"


def reference(run: Run, runs: list[Run]) -> Run | None:
    """bc-expert with the same seeds, updates and data, from the run's own variant if it has one."""
    for other in sorted(runs, key=lambda r: r.variant != run.variant):
        if (other.method, other.seeds, other.steps, other.data_key) == (
            "bc-expert",
            run.seeds,
            run.steps,
            run.data_key,
        ):
            return other
    return None


def score_table(runs: list[Run], space: str) -> str:
    head = ["variant", "method", "seeds", "updates", *(f"σ={s}" for s in SIGMAS)]
    head += ["Δ bc-expert σ=0.1", "Δ bc-expert σ=0.2"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for run in runs:
        ref = reference(run, runs)
        deltas = [
            mean_se(run.scores[space][s] - ref.scores[space][s])
            if ref is not None and run is not ref
            else "—"
            for s in ("0.1", "0.2")
        ]
        row = [run.variant, run.method, str(len(run.seeds)), f"{run.steps // 1000}k"]
        row += [mean_se(run.scores[space][s]) for s in SIGMAS] + deltas
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def held_out_curve(tsv: Path) -> tuple[float, int, float]:
    rows = np.genfromtxt(tsv, delimiter="\t", names=True)
    acc = (rows["disc_acc_expert"] + rows["disc_acc_supp"]) / 2
    best = int(acc.argmax())
    return float(acc[best]), int(rows["step"][best]), float(acc[-1])


def diagnostics(variant: str, folder: Path) -> list[str] | None:
    """The density and discriminator summaries, for variants that trained their own."""
    disc_dir = folder / "data" / "discriminator"
    if disc_dir.is_symlink():  # reused from another run, which has its own row
        return None
    density = json.loads((folder / "data" / "density" / ENV / "summary.json").read_text())
    disc = json.loads((disc_dir / ENV / "rail" / "summary.json").read_text())
    tsv = folder / "metrics" / "discriminator" / ENV / "rail.tsv"
    best, best_step, final = held_out_curve(tsv)
    eta, k_e, k_s = density["eta"], density["expert"]["gmm"], density["supp"]["gmm"]
    return [
        variant,
        f"{k_e['components']} / {k_s['components']}",
        f"{k_e['bic'][str(k_e['components'])]:.0f} / {k_s['bic'][str(k_s['components'])]:.0f}",
        f"{eta['fraction_below_1e-3']:.1%}",
        f"{eta['fraction_exactly_0']:.1%}",
        f"{eta['mean_on_expert']:.2f} / {eta['mean_on_supp']:.3f}",
        f"{best:.3f} @ {best_step // 1000}k → {final:.3f}",
        f"{disc['d_expert_in_sample']:.2f} / {disc['d_expert_held_out']:.2f}",
        f"{disc['fraction_at_floor']:.1%}",
        f"{disc['weight_mass_on_expert']:.2f}",
        f"{disc['effective_per_batch_64']:.1f}",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "ablations.md")
    args = parser.parse_args()
    main_params = yaml.safe_load((ROOT / "params.yaml").read_text())
    runs: list[Run] = []
    what: dict[str, str] = {}
    diag_rows: list[list[str]] = []
    for variant, question in VARIANTS.items():
        folder = ROOT if variant == "." else ROOT / "ablations" / variant
        if not (folder / "data" / "evaluation" / ENV).is_dir():
            print(f"skipped {variant}: no evaluation under {folder}/data/evaluation/{ENV}")
            continue
        params = yaml.safe_load((folder / "params.yaml").read_text())
        what[variant] = f"{question} ({changes(params, main_params)})" if variant != "." else question
        runs += load_runs(folder, variant)
        if (row := diagnostics(variant, folder)) is not None:
            diag_rows.append(row)
    diag_head = [
        "variant",
        "K (E / S)",
        "BIC (E / S)",
        "η̂ < 1e-3",
        "η̂ = 0",
        "η̂ mean on D_E / D_S",
        "held-out acc: best → final",
        "d̄ on D_E: train / held out",
        "d at floor",
        "w mass on D_E",
        "ESS per 64 (∝ w)",
    ]
    text = "\n\n".join(
        [
            "# Offline ablations (Hopper-v5)",
            "Generated by `benchmarks/ablation_report.py` from the runs of `benchmarks/ablate.py` "
            "(`ablations/NAME/`, not versioned). D4RL score, mean ± one standard error over seeds "
            "(each seed: 10 episodes). Δ: seed-paired difference to `bc-expert` with the same seeds "
            "and updates.",
            "## Variants",
            "\n".join(f"- `{name}`: {text}" for name, text in what.items()),
            "## std noise (the default)",
            score_table(runs, "std"),
            "## raw noise",
            score_table(runs, "raw"),
            "## Density and discriminator diagnostics (rail discriminator, mean over its seeds)",
            "held-out acc: mean of the expert and supplementary held-out accuracies, its best over "
            "training (at step) and at the end.",
            "\n".join(
                [
                    "| " + " | ".join(diag_head) + " |",
                    "|" + "---|" * len(diag_head),
                    *("| " + " | ".join(r) + " |" for r in diag_rows),
                ]
            ),
        ]
    )
    args.out.write_text(text + "\n")
    print(f"ablation report: {len(runs)} runs from {len(what)} variants -> {args.out}")


if __name__ == "__main__":
    main()
