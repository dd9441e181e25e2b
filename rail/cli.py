"""`rail`: one subcommand per pipeline stage. Every DVC stage calls `rail <stage>`."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from rail.errors import RailError


def _check_params(args: argparse.Namespace) -> str:
    from rail.stages.check_params import run_check_params

    return run_check_params(_params(args), args.params)


def _demos(args: argparse.Namespace) -> str:
    from rail.stages.demos import run_demos, summary_line

    start = time.monotonic()
    summary = run_demos(_params(args).demos, args.env, Path(args.out))
    return summary_line(summary, Path(args.out) / args.env, time.monotonic() - start)


def _density(args: argparse.Namespace) -> str:
    from rail.stages.density import run_density

    return run_density(_params(args), args.env)


def _discriminator(args: argparse.Namespace) -> str:
    from rail.stages.discriminator import run_discriminator

    return run_discriminator(_params(args), args.env, args.method)


def _dynamics(args: argparse.Namespace) -> str:
    from rail.stages.dynamics import run_dynamics

    return run_dynamics(_params(args), args.env)


def _policy(args: argparse.Namespace) -> str:
    from rail.stages.policy import run_policy

    return run_policy(_params(args), args.env, args.method)


def _evaluate(args: argparse.Namespace) -> str:
    from rail.stages.evaluate import run_evaluate

    return run_evaluate(_params(args), args.env, args.method)


def _report(args: argparse.Namespace) -> str:
    from rail.stages.report import run_report

    return run_report(_params(args))


def _online(args: argparse.Namespace) -> str:
    from rail.stages.online import run_online

    return run_online(_params(args), args.env, args.method, args.sigma, args.seed)


def _kappa_sweep(args: argparse.Namespace) -> str:
    from rail.stages.kappa_sweep import run_kappa_sweep

    return run_kappa_sweep(_params(args), args.env)


def _online_report(args: argparse.Namespace) -> str:
    from rail.stages.online_report import run_online_report

    return run_online_report(_params(args))


def _paper(args: argparse.Namespace) -> str:
    from rail.stages.paper import run_paper

    return run_paper(
        _params(args),
        args.paper,
        executor=args.executor,
        envs=args.envs.split(",") if args.envs else None,
        methods=args.methods.split(",") if args.methods else None,
        workers=args.workers,
        plan_only=args.plan,
        report_only=args.report_only,
    )


def _audit(args: argparse.Namespace) -> str:
    from rail.stages.audit import run_audit

    return run_audit(Path(args.path), Path(args.out) if args.out else None)


def _replay(args: argparse.Namespace) -> str:
    from rail.stages.replay import run_replay

    return run_replay(Path(args.mcap), Path(args.out) if args.out else None, view=not args.no_viewer)


def _params(args: argparse.Namespace):
    from rail.config import load_params
    from rail.envs import check_env_id

    params = load_params(args.params)
    if getattr(args, "env", None) is not None:
        check_env_id(args.env)
    return params


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rail",
        description="RAIL: robust offline to adaptive online imitation "
        "learning. Stages run in the order listed; `dvc repro` runs them all.",
    )
    parser.add_argument("--params", default="params.yaml", help="parameters file (default: params.yaml)")
    stages = parser.add_subparsers(title="stages", dest="stage", required=True, metavar="STAGE")

    def stage(
        name: str, run, text: str, *, env: bool = True, method: str | None = None
    ) -> argparse.ArgumentParser:
        sub = stages.add_parser(name, help=text, description=text)
        if env:
            sub.add_argument("--env", required=True, help="gymnasium env id, e.g. Hopper-v5")
        if method:
            sub.add_argument("--method", required=True, help=method)
        sub.set_defaults(run=run)
        return sub

    stage("check-params", _check_params, "validate the whole params.yaml before any stage runs", env=False)
    demos = stage("demos", _demos, "expert and supplementary demonstration datasets for one env")
    demos.add_argument("--out", default="data/demos", help="output root; the env's folder is written inside")
    stage(
        "density", _density, "GMM state densities, helper policies, density-ratio target and inclusion tables"
    )
    stage("discriminator", _discriminator, "the discriminator of one weighted method", method="rail or iswbc")
    stage(
        "dynamics",
        _dynamics,
        "the dynamics models of policy.methods (ccil, stable-bc): one per distinct settings, seeds stacked",
    )
    stage(
        "policy",
        _policy,
        "the policies of one offline method, seeds stacked",
        method="an offline method, a module of rail/methods/offline (NAME-WEIGHTING for an ablation row, e.g. "
        "rail-multiply)",
    )
    stage(
        "evaluate",
        _evaluate,
        "one method's policies in the noisy env, every sigma and noise space",
        method="a method of policy.methods",
    )
    stage("report", _report, "metrics/offline*.json and reports/offline.md from every evaluation", env=False)
    online = stage(
        "online",
        _online,
        "one lifelong online run with κ detection and updates, logged to MCAP and rerun",
        method="an online method, a module of rail/methods/online (rail, rail-noutm, bc-online, frozen, bi, gail)",
    )
    online.add_argument("--sigma", type=float, required=True, help="observation noise sigma")
    online.add_argument("--seed", type=int, required=True, help="the offline seed to deploy (one of 'seeds')")
    stage("kappa-sweep", _kappa_sweep, "the grid search of the shift threshold κ_TH (rail online runs)")
    stage("online-report", _online_report, "metrics/online.json, reports/online.md and curves", env=False)
    paper = stage(
        "paper",
        _paper,
        "the paper grid: compute its missing cells (stored in results/paper), then reports/paper.md",
        env=False,
    )
    paper.add_argument("--paper", default="paper.yaml", help="the grid's settings (default: paper.yaml)")
    paper.add_argument(
        "--executor",
        choices=["local", "ray"],
        default=os.environ.get("RAIL_EXECUTOR", "local"),
        help="local: in this process; ray: Ray tasks (an embedded instance, or the cluster at RAY_ADDRESS). "
        "Default: $RAIL_EXECUTOR or local",
    )
    paper.add_argument("--envs", help="only these envs of paper.yaml, comma-separated")
    paper.add_argument(
        "--methods",
        help="only these offline rows of paper.yaml (and its reference row; its other cells still run), comma-separated",
    )
    paper.add_argument(
        "--workers",
        type=int,
        help="cores of this machine to use (default: all); a cluster at RAY_ADDRESS uses its own",
    )
    paper.add_argument("--plan", action="store_true", help="print done / missing cells and the time left")
    paper.add_argument("--report-only", action="store_true", help="write the report from stored cells")
    audit = stage(
        "audit",
        _audit,
        "tables of one online run's MCAP, or a comparison of every run in a folder",
        env=False,
    )
    audit.add_argument("path", help="a run's .mcap file, or a folder of them (e.g. logs/online)")
    audit.add_argument("--out", help="folder for the tables as CSV (default: beside the input)")
    replay = stage(
        "replay", _replay, "rebuild a run's .rrd from its MCAP alone, and open the viewer", env=False
    )
    replay.add_argument("mcap", help="a run's .mcap file")
    replay.add_argument("--out", help="the .rrd to write (default: the MCAP path with .replay.rrd)")
    replay.add_argument("--no-viewer", action="store_true", help="only write the .rrd")
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = build_parser().parse_args(argv)
    try:
        print(args.run(args), flush=True)
    except RailError as exc:
        print(f"rail {args.stage}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rail {args.stage}: interrupted; no output was written", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
