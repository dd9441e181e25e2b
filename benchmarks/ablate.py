"""Run the offline stages for one variant of params.yaml in a scratch folder, reusing the main demos.

    .venv/bin/python benchmarks/ablate.py NAME [--set KEY=VALUE ...] [--from-stage demos|density|discriminator|policy]

KEY is dotted (e.g. density.helper_log_std_min=-2, policy.methods=[rail,bc-expert]); VALUE is YAML.
The variant lives in `ablations/NAME/` (ignored by git) with its own params.yaml, `data/` and
`reports/offline.md`; `data/demos` links to the main one (unless --from-stage demos rebuilds it, e.g. for a
coverage ablation), and with a later --from-stage the upstream outputs of the main pipeline are linked too, so
only the stages that the change touches run again.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("demos", "density", "discriminator", "policy", "evaluate")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--from-stage", choices=STAGES[:4], default="density")
    args = parser.parse_args()
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    for item in args.set:
        key, _, value = item.partition("=")
        *parents, leaf = key.split(".")
        node = params
        for part in parents:
            node = node[part]
        node[leaf] = yaml.safe_load(value)
    zoo = params["demos"]["zoo"]  # the variant runs two folders down: keep a relative agents folder valid
    zoo["agents_dir"] = str((ROOT / zoo["agents_dir"]).resolve())
    work = ROOT / "ablations" / args.name
    (work / "data").mkdir(parents=True, exist_ok=True)
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    first = STAGES.index(args.from_stage)
    for upstream in STAGES[:first]:  # from demos: nothing linked, so nothing is written through a link
        link = work / "data" / upstream
        if not link.exists():
            link.symlink_to(ROOT / "data" / upstream)
    rail = [sys.executable, "-m", "rail.cli"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for env_id in params["envs"]:
        jobs = [["demos", "--env", env_id], ["density", "--env", env_id]]
        jobs += [
            ["discriminator", "--env", env_id, "--method", m] for m in params["discriminator"]["methods"]
        ]
        jobs += [["policy", "--env", env_id, "--method", m] for m in params["policy"]["methods"]]
        jobs += [["evaluate", "--env", env_id, "--method", m] for m in params["policy"]["methods"]]
        for job in jobs:
            if STAGES.index(job[0]) >= first:
                subprocess.run([*rail, *job], cwd=work, env=env, check=True)
    subprocess.run([*rail, "report"], cwd=work, env=env, check=True)
    print((work / "reports" / "offline.md").read_text())


if __name__ == "__main__":
    main()
