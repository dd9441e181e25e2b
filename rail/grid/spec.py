"""The paper grid as data: `paper.yaml`'s settings and every cell they imply, each keyed by its resolved
configuration (so a result, once in `results/paper/`, is never recomputed for the same inputs).

Every cell runs on one data set (an env's demos + density settings) and one block of seeds stacked as one
model. Which executor runs a cell, how many threads it had and where it ran enter no key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from rail.config import (
    ENV_IDS,
    SUPPLEMENTARY_TIERS,
    Params,
    _check,
    _FieldError,
    config_key,
    from_dict,
    read_yaml,
)
from rail.errors import RailError
from rail.methods.online import DEFAULT_START, act_of, start_method
from rail.methods.online import method_settings as online_settings

CellKind = Literal["offline", "discriminator", "dynamics", "tsne", "online", "demonstrator"]


@dataclass(frozen=True)
class CoverageConfig:
    """The paper's coverage tables: `method` with D_S made of these tiers (the last set is the main grid's)."""

    method: str = "rail"
    sets: dict[str, list[str]] = field(
        default_factory=lambda: {
            "ME": ["medium-expert"],
            "ME+M": ["medium-expert", "medium"],
            "ME+M+MR": ["medium-expert", "medium", "medium-replay"],
            "ME+M+MR+R": ["medium-expert", "medium", "medium-replay", "random"],
        }
    )

    def __post_init__(self) -> None:
        for name, tiers in self.sets.items():
            _check(
                bool(tiers) and set(tiers) <= set(SUPPLEMENTARY_TIERS),
                f"sets.{name}",
                f"must list supplementary tiers among {list(SUPPLEMENTARY_TIERS)}",
            )


@dataclass(frozen=True)
class DiscriminatorSizesConfig:
    """The paper's discriminator figure: held-out loss over training for these expert-set sizes."""

    expert_episodes: list[int] = field(default_factory=lambda: [2, 10, 100])  # ≈ 1k / 10k / 100k in training
    methods: list[str] = field(default_factory=lambda: ["rail", "iswbc"])
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])

    def __post_init__(self) -> None:
        _check(
            all(e >= 2 for e in self.expert_episodes),
            "expert_episodes",
            "sizes must be >= 2 (one is held out)",
        )
        _check(len(self.seeds) > 0, "seeds", "must list at least one seed")


@dataclass(frozen=True)
class TsneConfig:
    """The paper's t-SNE figure of expert vs supplementary states (scikit-learn's TSNE)."""

    states_per_side: int = 1000  # a seeded subsample of D_E and of D_S
    perplexity: float = 30.0
    seed: int = 0

    def __post_init__(self) -> None:
        _check(self.states_per_side >= 10, "states_per_side", "must be >= 10")


@dataclass(frozen=True)
class OnlineGridConfig:
    """The paper's online comparison: every method from an offline policy of each seed (RAIL's unless the
    method names another), per σ; the other online settings are params.yaml's `online` group."""

    methods: list[str] = field(default_factory=lambda: ["rail", "rail-noutm", "bc-online", "frozen"])
    sigmas: list[float] = field(default_factory=lambda: [0.1, 0.2])
    noise_spaces: list[str] = field(default_factory=lambda: ["raw", "std"])  # the headline first
    stability_ema: float = 0.3  # α of the EMA in the learning-stability table: m_t = α R_t + (1 − α) m_{t−1}

    def __post_init__(self) -> None:
        from rail.config import OnlineConfig

        OnlineConfig(methods=self.methods, sigmas=self.sigmas)  # the same checks as params.yaml's
        _check(
            len(self.noise_spaces) > 0 and set(self.noise_spaces) <= {"raw", "std"},
            "noise_spaces",
            "must list raw and/or std",
        )
        _check(0 < self.stability_ema <= 1, "stability_ema", "must be in (0, 1]")


@dataclass(frozen=True)
class PaperConfig:
    """`paper.yaml`: what the paper grid runs; every other setting comes from params.yaml's groups."""

    envs: list[str] = field(default_factory=lambda: list(ENV_IDS))
    seeds: list[int] = field(default_factory=lambda: list(range(10)))  # the paper's 10 runs per cell
    seeds_per_cell: int = 5  # seeds stacked in one model, one task
    # env -> method -> seeds per cell of that method's offline cells there: fewer, for a task longer than a
    # sitting (a 5-seed block of Ant's stable-bc takes ≈ 2.7 h on one AMD EPYC core)
    seeds_per_cell_of: dict[str, dict[str, int]] = field(default_factory=dict)
    methods: list[str] = field(
        default_factory=lambda: ["bc-expert", "bc-all", "iswbc", "rail", "rail-filter"]
    )
    reference: str = "bc-expert"  # the method every seed-paired difference is taken to
    # method -> the variants set against it (each lacks or replaces a piece): the report's ablation tables
    ablations: dict[str, list[str]] = field(default_factory=dict)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    discriminator_sizes: DiscriminatorSizesConfig = field(default_factory=DiscriminatorSizesConfig)
    tsne: TsneConfig = field(default_factory=TsneConfig)
    online: OnlineGridConfig = field(default_factory=OnlineGridConfig)
    results: str = "results/paper"  # git-tracked per-cell results; the grid fills in what is missing
    cache: str = (
        "data/grid"  # each node's scratch copy of the data sets it built (demos + density), unversioned
    )

    def __post_init__(self) -> None:
        from rail.methods.offline import method_names, split_method

        for env_id in self.envs:
            _check(env_id in ENV_IDS, "envs", f"unknown env {env_id!r}; expected one of {list(ENV_IDS)}")
        _check(len(set(self.seeds)) == len(self.seeds) > 0, "seeds", "must list distinct seeds")
        _check(self.seeds_per_cell >= 1, "seeds_per_cell", "must be >= 1")
        for env_id, sizes in self.seeds_per_cell_of.items():
            _check(env_id in ENV_IDS, "seeds_per_cell_of", f"unknown env {env_id!r}")
            for m, size in sizes.items():
                _check(split_method(m)[0] in method_names(), "seeds_per_cell_of", f"unknown method {m!r}")
                _check(size >= 1, "seeds_per_cell_of", f"{env_id} {m}: must be >= 1")
        for m in [*self.methods, self.coverage.method, *self.discriminator_sizes.methods]:
            _check(split_method(m)[0] in method_names(), "methods", f"unknown method {m!r}")
        _check(self.reference in self.methods, "reference", "must be one of methods")
        for m, variants in self.ablations.items():
            for name in (m, *variants):
                _check(name in self.methods, "ablations", f"{name!r} is not one of methods")

    def blocks(self, env_id: str, method: str) -> list[tuple[int, ...]]:
        """The seed blocks of `method`'s offline cells on `env_id`."""
        size = self.seeds_per_cell_of.get(env_id, {}).get(method, self.seeds_per_cell)
        return seed_blocks(self.seeds, size)


def load_paper(path: str | Path = "paper.yaml") -> PaperConfig:
    path = Path(path)
    data = read_yaml(path, "run from the repository root, or pass --paper")
    try:
        return from_dict(PaperConfig, data or {}, source=str(path))
    except _FieldError as exc:
        raise RailError(f"{path}: field '{exc.key}': {exc}") from None


@dataclass(frozen=True)
class DataSpec:
    """One env's offline data set: what the demos and density stages would build from these settings."""

    env_id: str
    demos: Any  # DemosConfig
    density: Any  # DensityConfig
    name: str = ""  # how labels tell it from the env's main data set (not in the key)

    def config(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "demos": dataclasses.asdict(self.demos),
            "density": dataclasses.asdict(self.density),
        }

    @property
    def key(self) -> str:
        return config_key(self.config())


@dataclass(frozen=True)
class Cell:
    """One unit of the grid whose result is stored: a method's seed block on a data set (or a t-SNE)."""

    kind: CellKind
    data: DataSpec
    method: str  # "" for tsne
    seeds: tuple[int, ...]
    settings: dict[str, Any]  # the resolved groups the result depends on besides the data
    variant: str = ""  # what tells it apart in a label (e.g. the online σ); the key has it in settings

    def config(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "method": self.method,
            "seeds": list(self.seeds),
            "data": self.data.config(),
            "settings": self.settings,
        }

    @property
    def key(self) -> str:
        return config_key(self.config())

    @property
    def label(self) -> str:
        seeds = f"seeds {self.seeds[0]}-{self.seeds[-1]}" if self.seeds else ""
        parts = (self.kind, self.data.env_id, self.data.name, self.method, self.variant, seeds)
        return " ".join(x for x in parts if x)


def _without_methods(group: Any) -> dict[str, Any]:
    return {k: v for k, v in dataclasses.asdict(group).items() if k != "methods"}


def seed_blocks(seeds: list[int], size: int) -> list[tuple[int, ...]]:
    return [tuple(seeds[i : i + size]) for i in range(0, len(seeds), size)]


def data_spec(params: Params, env_id: str, name: str = "", **demos_changes: Any) -> DataSpec:
    return DataSpec(env_id, dataclasses.replace(params.demos, **demos_changes), params.density, name)


def offline_cell(params: Params, data: DataSpec, method: str, seeds: tuple[int, ...]) -> Cell:
    from rail.methods.offline import method_settings, needs_discriminator

    settings = {"policy": _without_methods(params.policy), "evaluate": dataclasses.asdict(params.evaluate)}
    if needs_discriminator(method) is not None:
        settings["discriminator"] = _without_methods(params.discriminator)
    if (options := method_settings(method, params.methods)) is not None:
        settings["method"] = dataclasses.asdict(options)  # only this method's cells depend on its settings
    return Cell("offline", data, method, seeds, settings)


def discriminator_cell(params: Params, data: DataSpec, method: str, seeds: tuple[int, ...]) -> Cell:
    from rail.methods.offline import method_settings

    settings = {"discriminator": _without_methods(params.discriminator)}
    if (options := method_settings(method, params.methods)) is not None:
        settings["method"] = dataclasses.asdict(options)  # its discriminator_loss reads them
    return Cell("discriminator", data, method, seeds, settings)


def dynamics_cell(params: Params, data: DataSpec, method: str, seeds: tuple[int, ...]) -> Cell | None:
    """The dynamics model `method` learns from on this data set and seeds (shared by every method with the
    same dynamics settings: the key has no method), or None."""
    from rail.methods.offline import method_settings, needs_dynamics

    settings = needs_dynamics(method, method_settings(method, params.methods), data.env_id)
    if settings is None:
        return None
    return Cell("dynamics", data, "", seeds, {"dynamics": dataclasses.asdict(settings)})


def filter_dynamics_cell(params: Params, data: DataSpec, method: str, seeds: tuple[int, ...]) -> Cell | None:
    """The process model of the Kalman estimator `method` acts on (shared by every method with the same
    filter settings), or None. Its lr anneals, which sets it apart from a dynamics cell of equal settings."""
    from rail.methods.offline import bc_kalman, method_settings, needs_filter_dynamics

    settings = needs_filter_dynamics(method, method_settings(method, params.methods))
    if settings is None:
        return None
    model = {"dynamics": dataclasses.asdict(settings), "anneal": bc_kalman.FILTER_ANNEAL}
    return Cell("dynamics", data, "", seeds, model, variant="kalman filter")


def online_cell(
    params: Params, data: DataSpec, method: str, sigma: float, space: str, seeds: tuple[int, ...]
) -> Cell:
    """A method's runs at one σ: RAIL's discriminator of each seed, and the policy of its START method."""
    act = act_of(method, params.online.act)
    leave_out = ("methods", "sigmas", "seeds", "temperature")  # τ is in the key of tempered cells only
    online = {k: v for k, v in dataclasses.asdict(params.online).items() if k not in leave_out}
    online |= {"noise_space": space, "act": act}
    if act == "tempered":
        online["temperature"] = params.online.temperature
    rail = offline_cell(params, data, DEFAULT_START, seeds).settings
    offline = {k: rail[k] for k in ("policy", "discriminator")}
    start = start_method(method)
    if start != DEFAULT_START:  # (from RAIL's policy, the key is what it was before START existed)
        deployed = offline_cell(params, data, start, seeds).settings
        offline["start"] = {
            "method": start,
            "settings": {k: v for k, v in deployed.items() if k != "evaluate"},
        }
    settings = {"online": online, "sigma": sigma, "offline": offline}
    if (options := online_settings(method, params.online_methods)) is not None:
        settings["method"] = dataclasses.asdict(options)
    return Cell("online", data, method, seeds, settings, variant=online_variant(sigma, space))


def online_variant(sigma: float, space: str) -> str:
    return f"σ={sigma:g} {space}"


def demonstrator_cell(params: Params, data: DataSpec) -> Cell | None:
    """The expert agent that recorded D_E, under the evaluation protocol; None where D_E was imported."""
    from rail.data.sources import resolve_plan

    if resolve_plan(data.demos, data.env_id)[0]["expert"] not in ("zoo", "train"):
        return None
    return Cell("demonstrator", data, "", (), {"evaluate": dataclasses.asdict(params.evaluate)})


def tsne_cell(paper: PaperConfig, data: DataSpec) -> Cell:
    return Cell("tsne", data, "", (), {"tsne": dataclasses.asdict(paper.tsne)})


def coverage_data(params: Params, env_id: str, tiers: list[str], name: str = "") -> DataSpec:
    sizes = params.demos.supplementary_transitions
    only = {t: sizes.get(t, 0) if t in tiers else 0 for t in sizes}
    return data_spec(params, env_id, f"D_S={name}" if name else "", supplementary_transitions=only)


def paper_cells(paper: PaperConfig, params: Params) -> list[Cell]:
    """Every cell of the paper grid, in the order they are best run: the main offline table first."""
    from rail.methods.offline import needs_discriminator

    cells: list[Cell] = []
    blocks = seed_blocks(paper.seeds, paper.seeds_per_cell)  # every cell's but the offline table's
    discriminators = sorted({d for m in paper.methods if (d := needs_discriminator(m)) is not None})
    for env_id in paper.envs:
        main = data_spec(params, env_id)
        cells += [offline_cell(params, main, m, b) for m in paper.methods for b in paper.blocks(env_id, m)]
        cells += [discriminator_cell(params, main, m, b) for m in discriminators for b in blocks]
        cells += [c for c in [demonstrator_cell(params, main)] if c is not None]
    for env_id in paper.envs:
        main = data_spec(params, env_id)
        cells += [
            online_cell(params, main, m, sigma, space, b)
            for space in paper.online.noise_spaces
            for sigma in paper.online.sigmas
            for m in paper.online.methods
            for b in blocks
        ]
    for env_id in paper.envs:
        cells.append(tsne_cell(paper, data_spec(params, env_id)))
        for name, tiers in paper.coverage.sets.items():
            data = coverage_data(params, env_id, tiers, name)
            cells += [offline_cell(params, data, paper.coverage.method, b) for b in blocks]
    sizes = paper.discriminator_sizes
    for env_id in paper.envs:
        for episodes in sizes.expert_episodes:
            data = data_spec(params, env_id, f"D_E={episodes}ep", expert_episodes=episodes)
            cells += [discriminator_cell(params, data, m, tuple(sizes.seeds)) for m in sizes.methods]
    unique: dict[str, Cell] = {}  # cells that resolve alike are one (the full coverage set = the main grid)
    for cell in cells:
        unique.setdefault(cell.key, cell)
    return list(unique.values())
