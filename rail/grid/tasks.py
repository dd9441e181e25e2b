"""What the grid's tasks compute. Plain functions of plain values, so that any executor can run them
(in-process, or a Ray worker on another machine: their inputs and outputs travel through its object store).

`threads` caps torch's and BLAS's threads in the task; results depend on it only through float rounding.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from rail.data.offline import load_offline
from rail.errors import RailError
from rail.evaluation import evaluate_protocol
from rail.grid.store import cpu_name
from rail.io import atomic_dir
from rail.methods.density import DensityModel, build_density
from rail.methods.discriminator import fit_discriminator
from rail.methods.offline import (
    Fitted,
    TrainingSet,
    fit,
    method_module,
    method_settings,
    needs_discriminator,
    split_method,
)
from rail.models.nets import digest, select_model
from rail.stages.demos import run_demos

T = TypeVar("T")


@dataclass(frozen=True)
class Output:
    """A task's value: what the driver stores (None: nothing), what downstream tasks receive, and wall
    times (to `costs.jsonl` only)."""

    stored: dict[str, Any] | None
    carry: Any = None
    timing: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Timed:
    """A task's Output, its wall time, the Ray node that ran it ("" in-process) and that node's CPU; or why it
    failed."""

    value: Output | None
    seconds: float
    node: str = ""
    cpu: str = ""
    error: str = ""  # the task's exception, or the failed task it needed: its dependants do not run


@contextmanager
def _task(root: str, threads: int) -> Iterator[None]:
    """Relative paths in the settings (zoo agents, imports) resolve against the driver's repository root."""
    cwd = os.getcwd()
    if Path(root).is_dir():
        os.chdir(root)
    torch.set_num_threads(threads)
    try:
        with threadpool_limits(threads), warnings.catch_warnings():
            # a Ray task's array inputs come from the object store read-only, and no task writes its inputs
            warnings.filterwarnings("ignore", "The given NumPy array is not writable", UserWarning)
            yield
    finally:
        os.chdir(cwd)


def timed(root: str, threads: int, fn: Callable[..., T], *args: Any) -> Timed:
    """Run fn(*args) as a task: in `root`, on `threads` threads, timed. A failure is returned, not raised, so
    that the rest of the grid goes on."""
    start = time.monotonic()
    try:
        with _task(root, threads):
            value = fn(*args)
    except Exception as exc:
        message = str(exc) if isinstance(exc, RailError) else f"{type(exc).__name__}: {exc}"
        return Timed(None, time.monotonic() - start, _ray_node(), cpu_name(), error=message)
    return Timed(value, time.monotonic() - start, _ray_node(), cpu_name())


def _ray_node() -> str:
    import sys

    ray = sys.modules.get("ray")  # imported in a Ray worker, never by the in-process executor's tasks
    return ray.get_runtime_context().get_node_id() if ray is not None and ray.is_initialized() else ""


def prepare(spec: Any, cache: str) -> Output:
    """An env's data set (demos + density model), from this node's cache `cache/<key>/` or built into it.
    The cache is scratch, never versioned; either way the arrays are read back from its files."""
    folder = Path(cache) / spec.key
    hit = data_path(cache, spec).exists()
    if not hit:
        _build_data(spec, folder)
    data = load_offline(folder / spec.env_id, spec.env_id)
    density = DensityModel.load(folder / "density.npz")
    density.check(data, folder / "density.npz")
    summary = json.loads((folder / "summary.json").read_text())
    return Output(summary, TrainingSet(data, density), {"cached": hit})


def _build_data(spec: Any, folder: Path) -> None:
    with atomic_dir(folder) as work:
        summary = run_demos(spec.demos, spec.env_id, work)
        density, _, report = build_density(load_offline(work / spec.env_id, spec.env_id), spec.density)
        density.save(work / "density.npz")
        tiers = {t: {k: v for k, v in s.items() if k != "dataset_score"} for t, s in summary["tiers"].items()}
        gmm = {side: report[side]["gmm"]["components"] for side in ("expert", "supp")}
        record = {"tiers": tiers, "roles": summary.get("roles"), "gmm": gmm}
        (work / "summary.json").write_text(json.dumps(record, indent=1) + "\n")


def model_paths(cache: str, name: str, cell: Any) -> list[Path]:
    """Where task `name` may find `cell`'s model on this node, the file `cached` writes last. An `offline`
    task's file serves `train` too (the same policies, with their evaluation), never the other way round."""
    folder = Path(cache) / "models"
    if name == "train":
        return [folder / f"{cell.key}.pt", folder / f"{cell.key}.train.pt"]
    return [folder / f"{cell.key}.pt"]


def data_path(cache: str, spec: Any) -> Path:
    """The file whose presence says `prepare` built `spec`'s data set on this node."""
    return Path(cache) / spec.key / "summary.json"


def cached(cache: str, name: str, cell: Any, *inputs: Timed | None) -> Output:
    """Task `name` of `cell`, its Output read from this node's cache `cache/models/<cell key>.pt` when an
    earlier grid run left it there, else computed and saved: a restarted grid does not train again the models
    (discriminators, dynamics models, the policies online cells start from) that later tasks take. The key is
    the cell's whole configuration; the cache is scratch, never versioned."""
    paths = model_paths(cache, name, cell)
    for kept in paths:
        if kept.exists():
            output = torch.load(kept, weights_only=False)  # this node's own file, written below
            return Output(output.stored, output.carry, {"cached": True})
    output = globals()[name](cell, *inputs)
    path = paths[-1]
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    torch.save(output, partial)
    os.replace(partial, path)  # whole or absent, also when a task is killed mid-write
    return output


def discriminate(cell: Any, prepared: Timed) -> Output:
    """Train a method's discriminator on a seed block; its log and weight report are kept, d and the
    models (too large for git) go on to the tasks that need them."""
    train = prepared.value.carry
    cfg = _group("discriminator", cell)
    fitted = fit_discriminator(
        train.data,
        train.density,
        cell.method,
        method_module(cell.method).discriminator_loss(cfg, _options(cell)),
        cfg,
        seeds=list(cell.seeds),
        desc=cell.label,
    )
    expert_rows = int((train.train & train.data.is_expert).sum())
    stored = {"log": fitted.log, "report": fitted.report, "expert_train_rows": expert_rows}
    return Output(stored, fitted)


def dynamics(cell: Any, prepared: Timed) -> Output:
    """A dynamics model per seed of the block (CCIL's, or a Kalman estimator's), for every method using it."""
    from rail import config
    from rail.models.dynamics import DynamicsSettings, fit_dynamics

    settings = config.from_dict(DynamicsSettings, cell.settings["dynamics"], source=f"cell {cell.label}")
    anneal = cell.settings.get("anneal", False)  # a Kalman estimator's process model
    model = fit_dynamics(
        prepared.value.carry, settings, seeds=list(cell.seeds), desc=cell.label, anneal=anneal
    )
    return Output(model.report, model)


def offline(
    cell: Any,
    prepared: Timed,
    discriminator: Timed | None = None,
    dynamics: Timed | None = None,
    filter_dynamics: Timed | None = None,
) -> Output:
    """Train a method's seed block and evaluate it under the protocol; the policies go on (online cells)."""
    fitted = _fit_offline(cell, prepared, discriminator, dynamics, filter_dynamics)
    results = evaluate_protocol(
        fitted.policy,
        cell.data.env_id,
        _group("evaluate", cell),
        prepared.value.carry.density.obs_std,
        desc=cell.label,
        estimator=fitted.estimator,
    )
    stored = {
        "rows": fitted.rows,
        "final_nll": fitted.log[-1]["loss"],
        "final": fitted.log[-1],  # the method's last log row (e.g. DWBC's d on each side)
        "extra": _plain(fitted.extra),  # what else it measured (CCIL's labels, its dynamics model's errors)
        "evaluation": results,
        "deployed": _deployed(fitted, cell),
    }
    return Output(stored, fitted)


def train(
    cell: Any,
    prepared: Timed,
    discriminator: Timed | None = None,
    dynamics: Timed | None = None,
    filter_dynamics: Timed | None = None,
) -> Output:
    """`offline` without the evaluation: the policies of a cell whose result is stored already, for the
    online cells that start from them (the stored result keeps what they scored and what they were)."""
    fitted = _fit_offline(cell, prepared, discriminator, dynamics, filter_dynamics)
    return Output({"deployed": _deployed(fitted, cell)}, fitted)


def _fit_offline(
    cell: Any,
    prepared: Timed,
    discriminator: Timed | None,
    dynamics: Timed | None,
    filter_dynamics: Timed | None,
) -> Fitted:
    """An offline cell's policies (and estimator), trained on its data set and the models it takes."""
    base = prepared.value.carry
    d = {}
    if discriminator is not None:
        d[needs_discriminator(cell.method)] = discriminator.value.carry.d.astype(np.float32)
    shared = [x.value.carry if x is not None else None for x in (dynamics, filter_dynamics)]
    train = TrainingSet(base.data, base.density, d, *shared)
    policy_cfg = _group("policy", cell)
    return fit(
        cell.method, train, policy_cfg, seeds=list(cell.seeds), options=_options(cell), desc=cell.label
    )


def _deployed(fitted: Fitted, cell: Any) -> list[str]:
    """The digest of what each seed of the block acts with."""
    return [digest(*_seed_k(fitted.policy, fitted.estimator, k)) for k in range(len(cell.seeds))]


def _seed_k(policy: Any, estimator: Any, k: int) -> tuple[Any, Any]:
    """What seed k of a block acts with, as its own copies: its policy and its estimator (None: the
    observation)."""
    return select_model(policy, k), estimator.for_seed(k) if estimator is not None else None


def _plain(value: Any) -> Any:
    """numpy scalars and arrays as JSON's numbers and lists."""
    return json.loads(json.dumps(value, default=lambda x: x.tolist() if hasattr(x, "tolist") else str(x)))


def online(cell: Any, prepared: Timed, discriminator: Timed, policy: Timed) -> Output:
    """Lifelong runs of one online method at one σ, one per seed of the block, from the offline policy of its
    START method (and its estimator) and RAIL's discriminator of that seed (no MCAP: the grid keeps
    per-episode numbers)."""
    from rail.methods.losses import bc_weights
    from rail.online.run import run_episodes
    from rail.stages.online import Run, build_run, summarise

    train, deployed = prepared.value.carry, policy.value.carry
    cfg = _group("online", cell)
    sigma = cell.settings["sigma"]
    runs, update_seconds = {}, []
    for k, seed in enumerate(cell.seeds):
        policy_k, estimator_k = _seed_k(deployed.policy, deployed.estimator, k)
        start = digest(policy_k, estimator_k)  # before any update trains the copies
        run = Run(cell.data.env_id, cell.method, sigma, seed, cfg.kappa_threshold, cfg.episodes)
        spec = build_run(
            cfg,
            run,
            train.data,
            train.density,
            policy_k,
            select_model(discriminator.value.carry.disc, k),
            bc_weights(discriminator.value.carry.d[k]),
            _online_options(cell),
            estimator=estimator_k,
        )
        result = run_episodes(spec, None, desc=f"{cell.label} seed {seed}")
        runs[str(seed)] = {
            "summary": summarise(result.episodes),
            "deployed": start,
            "episodes": result.episodes,
        }
        update_seconds.append(round(sum(result.update_seconds), 3))
    return Output({"runs": runs}, timing={"update_seconds": update_seconds})


def demonstrator(cell: Any, prepared: Timed) -> Output:
    """The agent that recorded D_E, evaluated under the protocol (one policy: its episodes are the samples)."""
    from rail.data.demonstrator import expert_demonstrator

    train = prepared.value.carry
    policy = expert_demonstrator(cell.data.demos, Path(train.data.folder), cell.data.env_id)
    cfg = _group("evaluate", cell)
    results = evaluate_protocol(policy, cell.data.env_id, cfg, train.density.obs_std, desc=cell.label)
    return Output({"evaluation": results})


def tsne(cell: Any, prepared: Timed) -> Output:
    """A 2-D t-SNE of a seeded subsample of expert and supplementary states (z-scored)."""
    from sklearn.manifold import TSNE

    cfg = cell.settings["tsne"]
    data, density = prepared.value.carry.data, prepared.value.carry.density
    rng = np.random.default_rng(cfg["seed"])
    n = cfg["states_per_side"]
    parts = [np.flatnonzero(data.is_expert), np.flatnonzero(~data.is_expert)]
    idx = np.concatenate([rng.choice(p, min(n, len(p)), replace=False) for p in parts])
    z = (data.obs[idx] - density.obs_mean) / density.obs_std
    xy = TSNE(perplexity=cfg["perplexity"], random_state=cfg["seed"], init="pca").fit_transform(z)
    return Output({"xy": np.round(xy, 3).tolist(), "tier": [data.tiers[t] for t in data.tier[idx]]})


def _options(cell: Any) -> Any:
    """The cell method's own settings (None for a method without)."""
    if "method" not in cell.settings:
        return None
    return method_settings(cell.method, {split_method(cell.method)[0]: cell.settings["method"]})


def _online_options(cell: Any) -> Any:
    """The cell online method's own settings (None for a method without)."""
    from rail.methods.online import method_settings as online_settings

    return online_settings(cell.method, {cell.method: cell.settings.get("method", {})})


def _group(name: str, cell: Any) -> Any:
    """A settings group of the cell as the config dataclass the library takes."""
    from rail import config

    cls = {
        "policy": config.PolicyConfig,
        "evaluate": config.EvaluateConfig,
        "discriminator": config.DiscriminatorConfig,
        "online": config.OnlineConfig,
    }[name]
    return config.from_dict(cls, cell.settings[name], source=f"cell {cell.label}", prefix=f"{name}.")
