"""`rail`: one subcommand per pipeline stage. Every DVC stage calls `rail <stage>`."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from rail.errors import RailError


def _demos(args: argparse.Namespace) -> None:
    from rail.config import load_params
    from rail.envs import check_env_id
    from rail.stages.demos import run_demos, summary_line

    params = load_params(args.params)
    check_env_id(args.env)
    out_root = Path(args.out)
    summary = run_demos(params.demos, args.env, out_root)
    print(summary_line(summary, out_root / args.env))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rail",
        description="RAIL: robust offline to adaptive online imitation "
        "learning. Stages run in the order listed; `dvc repro` runs them all.",
    )
    parser.add_argument("--params", default="params.yaml", help="parameters file (default: params.yaml)")
    stages = parser.add_subparsers(title="stages", dest="stage", required=True, metavar="STAGE")
    demos = stages.add_parser("demos", help="expert and supplementary demonstration datasets for one env")
    demos.add_argument("--env", required=True, help="gymnasium env id, e.g. Hopper-v5")
    demos.add_argument("--out", default="data/demos", help="output root; the env's folder is written inside")
    demos.set_defaults(run=_demos)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = build_parser().parse_args(argv)
    try:
        args.run(args)
    except RailError as exc:
        print(f"rail {args.stage}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rail {args.stage}: interrupted; no output was written", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
