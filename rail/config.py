"""Typed, validated views of `params.yaml`: one frozen dataclass per group.

Every field is documented where it is declared. Loading is strict: an unknown key, a wrong type or a bad value
stops with a `RailError` naming the file and the dotted field.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from rail.errors import RailError

ENV_IDS = ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5")
TIERS = ("expert", "medium-expert", "medium", "medium-replay", "random")
SUPPLEMENTARY_TIERS = TIERS[1:]
Source = Literal["auto", "zoo", "train", "minari", "d4rl"]
TierSource = Literal["zoo", "train", "minari", "d4rl"]
FILE_SOURCES = ("minari", "d4rl")
D4RL_PAPER_EXPERT_EPISODES = 10  # the paper's realistic D_E: the first 10 episodes of D4RL's expert file
T = TypeVar("T")


@dataclass(frozen=True)
class ZooConfig:
    """Rolling out pretrained agents in an rl-baselines3-zoo folder (`ALGO/ENV-v3_1/ENV-v3.zip`)."""

    agents_dir: str = "../shared/agents"  # the zoo folder; referenced, never copied into the repo
    expert: str = "auto"  # algo whose agent is the expert; auto = the best measured return
    # algo of the medium agent; auto = return nearest 1/3 of the expert's (D4RL); noisy-expert = the expert
    # with Gaussian action noise (noisy_expert_std), a stand-in where the folder has one agent for the env
    medium: str = "auto"
    # action noise of noisy-expert; measured (tqc, 8 episodes): Hopper 3062 -> 833, HalfCheetah at 0.5 11519 -> 3927
    noisy_expert_std: float = 0.3
    probe_episodes: int = 5  # episodes per agent; roles are chosen by the median return

    def __post_init__(self) -> None:
        _check(self.probe_episodes >= 1, "probe_episodes", "must be >= 1")
        _check(self.noisy_expert_std > 0, "noisy_expert_std", "must be > 0")
        _check(self.expert != "noisy-expert", "expert", "noisy-expert is a stand-in for medium only")
        _check(
            self.expert == "auto" or self.medium != self.expert,
            "medium",
            f"names the expert's agent ({self.expert}) too: medium must be another agent, or noisy-expert",
        )


@dataclass(frozen=True)
class TrainConfig:
    """The self-contained D4RL recipe: an SB3 SAC expert trained here, with checkpoints."""

    total_steps: int = 50_000  # SAC environment steps (about 60/s on one core here)
    learning_starts: int = 10_000  # uniform-random steps before learning (they open the replay buffer)
    checkpoints: int = 10  # evenly spaced policy snapshots; medium is chosen among them
    eval_episodes: int = 3  # episodes to measure each checkpoint's return

    def __post_init__(self) -> None:
        _check(self.total_steps >= 2, "total_steps", "must be >= 2")
        _check(0 <= self.learning_starts < self.total_steps, "learning_starts", "must be in [0, total_steps)")
        _check(self.checkpoints >= 1, "checkpoints", "must be >= 1")
        _check(self.eval_episodes >= 1, "eval_episodes", "must be >= 1")


@dataclass(frozen=True)
class DemosConfig:
    """The `demos` stage: expert and supplementary demonstration datasets per env."""

    # the source of every tier not in tier_sources; auto = zoo where agents_dir has agents, else train
    source: Source = "auto"
    # d4rl-paper: the paper's recipe, every tier from a D4RL file in imports: D_E the first 10 episodes of
    # the expert file, D_S the four tiers subsampled to supplementary_transitions
    preset: Literal["none", "d4rl-paper"] = "none"
    seed: int = 0  # seeds every rollout, the SAC run and the random tier
    deterministic: bool = False  # False: sample the demonstrators' stochastic policies, as D4RL did
    n_envs: int = 16  # environments stepped in lockstep so that the policy runs on batches
    # size of D_E (the paper's realistic setting: 10 episodes, about 10k steps); an imported expert file
    # gives its first expert_episodes episodes
    expert_episodes: int = 10
    # transitions per supplementary tier, exact; their union is D_S (absent or 0 = tier left out, whatever
    # its source). An imported file is subsampled to it (seeded whole episodes, the last one cut), or taken
    # whole when it is smaller
    supplementary_transitions: dict[str, int] = field(
        default_factory=lambda: {
            "medium-expert": 50_000,
            "medium": 50_000,
            "medium-replay": 50_000,
            "random": 50_000,
        }
    )
    zoo: ZooConfig = field(default_factory=ZooConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    # env -> tier -> source, overriding `source` for that tier (e.g. D_E from a file, D_S from the zoo)
    tier_sources: dict[str, dict[str, TierSource]] = field(default_factory=dict)
    # env -> tier -> path of the file (d4rl) or folder (minari) of each tier whose source is a file source
    imports: dict[str, dict[str, str]] = field(default_factory=dict)
    # step a seeded sample of every imported file in the env (set_state, action, next observation compared)
    verify_imports: bool = True

    def __post_init__(self) -> None:
        _check(self.n_envs >= 1, "n_envs", "must be >= 1")
        _check(self.expert_episodes >= 1, "expert_episodes", "must be >= 1")
        for tier, n in self.supplementary_transitions.items():
            _check(
                tier in SUPPLEMENTARY_TIERS,
                f"supplementary_transitions.{tier}",
                f"unknown tier; expected one of {list(SUPPLEMENTARY_TIERS)}",
            )
            _check(n >= 0, f"supplementary_transitions.{tier}", "must be >= 0")
        for env_id, paths in self.imports.items():
            _check(env_id in ENV_IDS, f"imports.{env_id}", f"unknown env; expected one of {list(ENV_IDS)}")
            for tier in paths:
                _check(
                    tier in TIERS, f"imports.{env_id}.{tier}", f"unknown tier; expected one of {list(TIERS)}"
                )
        for env_id, sources in self.tier_sources.items():
            _check(
                env_id in ENV_IDS, f"tier_sources.{env_id}", f"unknown env; expected one of {list(ENV_IDS)}"
            )
            for tier in sources:
                _check(
                    tier in TIERS,
                    f"tier_sources.{env_id}.{tier}",
                    f"unknown tier; expected one of {list(TIERS)}",
                )
        if self.preset == "d4rl-paper":
            self._check_d4rl_paper()
        for env_id in {*self.imports, *self.tier_sources}:
            self._plan(env_id)

    def _check_d4rl_paper(self) -> None:
        _check(
            self.source in ("auto", "d4rl") and not self.tier_sources,
            "preset",
            "d4rl-paper reads every tier from a D4RL file: leave source at auto (or d4rl) and tier_sources empty",
        )
        _check(
            self.expert_episodes == D4RL_PAPER_EXPERT_EPISODES,
            "expert_episodes",
            f"the d4rl-paper preset takes the first {D4RL_PAPER_EXPERT_EPISODES} episodes; set it to "
            f"{D4RL_PAPER_EXPERT_EPISODES} or preset: none",
        )
        for tier in SUPPLEMENTARY_TIERS:
            _check(
                self.supplementary_transitions.get(tier, 0) > 0,
                f"supplementary_transitions.{tier}",
                "the d4rl-paper preset mixes all four supplementary tiers: give it a size > 0",
            )

    def tier_plan(self, env_id: str) -> dict[str, str]:
        """Tier -> source for `env_id` (`auto` unresolved), in tier order; tiers of size 0 are left out."""
        try:
            return self._plan(env_id)
        except _FieldError as exc:
            raise RailError(f"params.yaml: field 'demos.{exc.key}': {exc}") from None

    def _plan(self, env_id: str) -> dict[str, str]:
        default = "d4rl" if self.preset == "d4rl-paper" else self.source
        overrides, paths = self.tier_sources.get(env_id, {}), self.imports.get(env_id, {})
        wanted = ["expert"] + [t for t in SUPPLEMENTARY_TIERS if self.supplementary_transitions.get(t, 0) > 0]
        for tier in overrides:
            _check(
                tier in wanted,
                f"tier_sources.{env_id}.{tier}",
                f"the tier is left out (supplementary_transitions.{tier} is 0 or absent); give it a size",
            )
        plan = {tier: overrides.get(tier, default) for tier in wanted}
        for tier, source in plan.items():
            origin = f"tier_sources.{env_id}.{tier}" if tier in overrides else "source"
            _check(
                source not in FILE_SOURCES or tier in paths,
                f"imports.{env_id}.{tier}",
                f"tier {tier} comes from a {source} file (demos.{origin}) but has no path here: add one"
                + ("" if tier == "expert" else f", or set demos.supplementary_transitions.{tier}: 0"),
            )
            _check(
                source in FILE_SOURCES or tier not in paths,
                f"imports.{env_id}.{tier}",
                f"tier {tier} comes from {source} (demos.{origin}), so this path would be ignored: set "
                f"demos.tier_sources.{env_id}.{tier} to d4rl or minari, or remove the path",
            )
        return plan


@dataclass(frozen=True)
class DensityConfig:
    """The `density` stage: z-score statistics, GMM state densities, helper policies, inclusion tables."""

    holdout_fraction: float = 0.2  # episodes per tier held out for measurement (CDF tables, accuracies)
    # GMM K; several = the lowest BIC wins. 32: BIC's choice among 2 / 8 / 32 (reports/ablations.md)
    components: list[int] = field(default_factory=lambda: [32])
    reg_covar: float = 1e-4  # added to GMM covariance diagonals (z-scored units)
    max_fit_states: int = 50_000  # GMMs are fit on a seeded subsample of at most this many states
    helper_steps: int = 10_000  # BC updates of each helper policy π̃_E, π̃_S
    helper_log_std_min: float = -5.0  # [decision] floor of the helpers' log σ (SPEC pitfall: η̂ saturation)
    inclusion_alpha: float = 0.5  # [decision] P_X(s) = min(1, F_X(log p_X(s)) / α)
    seed: int = 0

    def __post_init__(self) -> None:
        _check(0 < self.holdout_fraction < 1, "holdout_fraction", "must be in (0, 1)")
        _check(len(self.components) > 0 and min(self.components) >= 1, "components", "must list K >= 1")
        _check(self.reg_covar > 0, "reg_covar", "must be > 0")
        _check(self.max_fit_states >= 100, "max_fit_states", "must be >= 100")
        _check(self.helper_steps >= 1, "helper_steps", "must be >= 1")
        _check(0 < self.inclusion_alpha <= 1, "inclusion_alpha", "must be in (0, 1]")


def _online_methods() -> Any:
    from rail.methods import online

    return online


def _check_method_settings(group: str, settings: dict[str, dict[str, Any]], registry: Any) -> None:
    """Each entry of a `methods`-like group names a method of `registry` with a Settings class, and fills it."""
    for name, options in settings.items():
        _check(name in registry.method_names(), f"{group}.{name}", "unknown method")
        cls = registry.settings_class(name)
        _check(cls is not None, f"{group}.{name}", "this method has no settings of its own")
        try:
            from_dict(cls, options, source="", prefix="")
        except RailError as exc:
            raise _FieldError(f"{group}.{name}", str(exc).removeprefix(": ")) from None


def _offline_methods() -> Any:
    """The method registry (imported late: its modules import this one)."""
    from rail.methods import offline

    return offline


@dataclass(frozen=True)
class DiscriminatorConfig:
    """The `discriminator` stage: d_φ for each weighted method, one per seed."""

    methods: list[str] = field(default_factory=lambda: ["rail", "iswbc"])  # methods that train their own
    steps: int = 20_000
    batch_size: int = 64
    lr: float = 5e-4
    hidden: list[int] = field(default_factory=lambda: [256, 256, 256])
    clip: float = 0.01  # d is clipped to [clip, 1 - clip]
    lambda_warm_steps: int = 10_000  # λ(t) = 1 up to here, then 1/(1 + ln(t - warm + 1))
    supp_weight: Literal["one", "density_ratio"] = "one"  # [decision] c in L_disc: 1 (ISWBC form) or p_S/p_E
    supp_weight_max: float = 10.0  # clip of c = p_S/p_E
    iswbc_grad_penalty: float = 1.0  # ISWBC's gradient-penalty coefficient
    log_every: int = 500

    def __post_init__(self) -> None:
        registry = _offline_methods()
        for m in self.methods:
            _check(m in registry.method_names(), "methods", f"unknown method {m!r}")
            _check(registry.trains_discriminator(m), "methods", f"method {m!r} trains no discriminator")
        _check(self.steps >= 1 and self.batch_size >= 1, "steps", "steps and batch_size must be >= 1")
        _check(0 < self.clip < 0.5, "clip", "must be in (0, 0.5)")
        _check(
            0 <= self.lambda_warm_steps <= self.steps,
            "lambda_warm_steps",
            f"must be in [0, steps = {self.steps}]: past the last step lambda would never decay",
        )


@dataclass(frozen=True)
class PolicyConfig:
    """The `policy` stage: every method trained on the same data and budget, seeds stacked."""

    # modules of rail.methods.offline; `NAME-WEIGHTING` = NAME with another weighting (an ablation row)
    methods: list[str] = field(default_factory=lambda: ["bc-expert", "bc-all", "iswbc", "rail"])
    weighting: Literal["multiply", "normalize", "sample", "capped", "filter"] = "sample"  # [decision] w in BC
    weight_cap: float = 10.0  # `capped` (not the paper): minibatches drawn ∝ min(w, cap) instead of ∝ w
    filter_d: float = 0.5  # `filter` (not the paper): minibatches drawn uniformly from the rows with d > this
    steps: int = 30_000
    batch_size: int = 64
    lr: float = 5e-4
    hidden: list[int] = field(default_factory=lambda: [256] * 5)
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    log_every: int = 1000
    # bfloat16 (an option, not the paper): the policy's matmuls under CPU autocast, 1.4–2× faster for 10
    # stacked seeds on a CPU with AVX512-BF16 (benchmarks/README.md); weights, loss and Adam stay float32
    precision: Literal["float32", "bfloat16"] = "float32"

    def __post_init__(self) -> None:
        registry = _offline_methods()
        for m in self.methods:
            base, weighting = registry.split_method(m)
            _check(
                base in registry.method_names(),
                "methods",
                f"unknown method {m!r}; expected one of {registry.method_names()} (or NAME-WEIGHTING, "
                f"WEIGHTING one of {list(registry.WEIGHTINGS)})",
            )
            _check(
                weighting is None or registry.needs_discriminator(m) is not None,
                "methods",
                f"{m!r}: method {base!r} has no discriminator weights to weight by",
            )
        _check(self.steps >= 1 and self.batch_size >= 1, "steps", "steps and batch_size must be >= 1")
        _check(self.weight_cap > 0, "weight_cap", "must be > 0")
        _check(0 < self.filter_d < 1, "filter_d", "must be in (0, 1)")


@dataclass(frozen=True)
class EvaluateConfig:
    """The `evaluate` stage: every method x sigma x seed, in both noise spaces, with fixed evaluation seeds."""

    sigmas: list[float] = field(default_factory=lambda: [0.0, 0.05, 0.1, 0.2])
    # [decision] raw: N(0, σ²) as the paper writes it, the headline; std: N(0, (σ·std_i)²); the first leads the report
    noise_spaces: list[str] = field(default_factory=lambda: ["raw", "std"])
    episodes: int = 10  # per seed and cell
    seed: int = 1000  # evaluation episodes and noise are seeded from this, the same for every method

    def __post_init__(self) -> None:
        _check(all(s >= 0 for s in self.sigmas), "sigmas", "must be >= 0")
        _check(
            len(self.noise_spaces) > 0 and set(self.noise_spaces) <= {"std", "raw"},
            "noise_spaces",
            "must list std and/or raw",
        )
        _check(self.episodes >= 1, "episodes", "must be >= 1")


@dataclass(frozen=True)
class OnlineConfig:
    """The `online` stage: lifelong deployment of the offline RAIL policy with κ detection and UTM updates."""

    methods: list[str] = field(default_factory=lambda: ["rail", "rail-noutm", "bc-online", "frozen"])
    sigmas: list[float] = field(default_factory=lambda: [0.1])  # observation noise of the online env
    seeds: list[int] = field(default_factory=lambda: [0])  # offline seeds deployed (each a separate run)
    noise_space: Literal["std", "raw"] = "raw"  # [decision] as evaluate.noise_spaces; raw is the headline
    episodes: int = 20  # per run; the policy and discriminator carry over between them
    act: Literal["sample", "mean", "tempered"] = "sample"  # [decision] sample a ~ π(·|s): weighted BC on μ(s)
    #   alone would clone the policy's own mean, a fixed point with nothing to learn
    temperature: float = 0.25  # [decision] τ of "tempered" actions μ(s) + τ·σ(s)·ε (methods acting so),
    #   fixed before any run, not swept
    kappa_threshold: float = 0.4  # κ_TH (the paper's grid-search optimum)
    kappa_combine: Literal["mean", "max"] = "mean"  # [decision] κ = mean(P_E, P_S) (paper) or max
    n_ds: int = 20  # N_ds: consecutive shifted steps that trigger an update
    buffer_size: int = 20_000  # [decision] D_X keeps all shifted experience, a FIFO capped here
    disc_steps: int = 20  # discriminator gradient steps per update (L_on)
    policy_steps: int = 20  # weighted-BC gradient steps per update
    batch_size: int = 64
    lr: float = 5e-4
    offline_share: float = 0.5  # [decision] share of D_O in each BC batch (the rest from D_X)
    pool_size: int = 2048  # D_X rows scored by d per update, resampled ∝ w
    seed: int = 2000  # episode starts and noise draws, the same for every method

    def __post_init__(self) -> None:
        names = _online_methods().method_names()
        for m in self.methods:
            _check(m in names, "methods", f"unknown method {m!r}; expected one of {names}")
        _check(all(s >= 0 for s in self.sigmas) and len(self.sigmas) > 0, "sigmas", "must list sigmas >= 0")
        _check(len(self.seeds) > 0, "seeds", "must list at least one seed")
        _check(self.episodes >= 1, "episodes", "must be >= 1")
        _check(0 <= self.kappa_threshold <= 1, "kappa_threshold", "must be in [0, 1]")
        _check(self.n_ds >= 1, "n_ds", "must be >= 1")
        _check(0 < self.temperature <= 1, "temperature", "must be in (0, 1]")
        _check(self.buffer_size >= self.n_ds, "buffer_size", "must be >= n_ds")
        _check(self.disc_steps >= 0 and self.policy_steps >= 0, "disc_steps", "steps must be >= 0")
        _check(self.batch_size >= 2, "batch_size", "must be >= 2")
        _check(0 <= self.offline_share < 1, "offline_share", "must be in [0, 1)")
        _check(self.pool_size >= self.batch_size, "pool_size", "must be >= batch_size")


@dataclass(frozen=True)
class KappaSweepConfig:
    """The `kappa-sweep` stage: the paper's grid search of κ_TH, rail runs at one σ and seed."""

    thresholds: list[float] = field(default_factory=lambda: [round(0.1 * i, 1) for i in range(11)])
    sigma: float = 0.1
    seed: int = 0  # the offline seed deployed
    episodes: int = 5

    def __post_init__(self) -> None:
        _check(
            all(0 <= t <= 1 for t in self.thresholds) and self.thresholds, "thresholds", "must lie in [0, 1]"
        )
        _check(self.sigma >= 0, "sigma", "must be >= 0")
        _check(self.episodes >= 1, "episodes", "must be >= 1")


@dataclass(frozen=True)
class Params:
    """The whole of `params.yaml`."""

    envs: list[str] = field(default_factory=lambda: ["Hopper-v5"])  # the envs every stage's matrix runs over
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])  # models per method, trained stacked
    demos: DemosConfig = field(default_factory=DemosConfig)
    density: DensityConfig = field(default_factory=DensityConfig)
    discriminator: DiscriminatorConfig = field(default_factory=DiscriminatorConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    online: OnlineConfig = field(default_factory=OnlineConfig)
    kappa_sweep: KappaSweepConfig = field(default_factory=KappaSweepConfig)
    # settings of the offline methods that have their own (a `Settings` dataclass in the method's module):
    # {NAME: {field: value}}; a method absent here takes its defaults
    methods: dict[str, dict[str, Any]] = field(default_factory=dict)
    # the same for the online methods (rail.methods.online)
    online_methods: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check(len(self.envs) > 0, "envs", "must list at least one env")
        for env_id in self.envs:
            _check(env_id in ENV_IDS, "envs", f"unknown env {env_id!r}; expected one of {list(ENV_IDS)}")
            try:
                self.demos._plan(env_id)  # a file source without a path for one of the envs run
            except _FieldError as exc:
                raise _FieldError(f"demos.{exc.key}", str(exc)) from None
        _check(
            len(self.seeds) > 0 and len(set(self.seeds)) == len(self.seeds),
            "seeds",
            "must list distinct seeds",
        )
        _check_method_settings("methods", self.methods, _offline_methods())
        _check_method_settings("online_methods", self.online_methods, _online_methods())
        for method in self.policy.methods:
            disc = _offline_methods().needs_discriminator(method)
            _check(
                disc is None or disc in self.discriminator.methods,
                "policy.methods",
                f"{method!r} needs the {disc!r} discriminator; add {disc!r} to discriminator.methods",
            )
        online = _online_methods()
        for m in self.online.methods:  # the stages train no other policy for an online run to start from
            start = online.start_method(m)
            _check(
                start == online.DEFAULT_START,
                "online.methods",
                f"{m!r} deploys the offline {start!r} policy, which only the paper grid trains for it: list it "
                "in paper.yaml's online.methods",
            )
        if self.online.methods:  # every online run starts from the offline rail policy and discriminator
            _check(
                "rail" in self.policy.methods and "rail" in self.discriminator.methods,
                "online.methods",
                "online runs start from the offline 'rail' policy; list 'rail' in policy.methods and "
                "discriminator.methods",
            )
        for seed in self.online.seeds:
            _check(
                seed in self.seeds,
                "online.seeds",
                f"seed {seed} is not one of the offline 'seeds' {self.seeds}",
            )
        _check(
            self.kappa_sweep.seed in self.seeds,
            "kappa_sweep.seed",
            f"must be one of the offline 'seeds' {self.seeds}",
        )


class _FieldError(ValueError):
    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key


def config_key(config: dict[str, Any]) -> str:
    """16 hex digits of sha256 over the canonical JSON of a resolved configuration (the grid's cells, the
    dynamics stage's models)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


def _check(ok: bool, key: str, message: str) -> None:
    if not ok:
        raise _FieldError(key, message)


def read_yaml(path: Path, hint: str) -> Any:
    """A YAML file's content; a missing or malformed file is a RailError naming it (`hint`: how to fix)."""
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise RailError(f"{path}: file not found ({hint})") from None
    except yaml.YAMLError as exc:
        raise RailError(f"{path}: not valid YAML: {exc}") from None


def load_params(path: str | Path = "params.yaml") -> Params:
    """Read and validate `params.yaml`."""
    path = Path(path)
    data = read_yaml(path, "run from the repository root, or pass --params")
    if data is None:
        raise RailError(
            f"{path}: empty; it must hold every group the stages read (see the repository's params.yaml)"
        )
    return from_dict(Params, data, source=str(path))


def from_dict(cls: type[T], data: Any, *, source: str, prefix: str = "") -> T:
    """Build dataclass `cls` from a mapping, checking every key, type and value."""
    where = f"{source}: field '{prefix.rstrip('.')}'" if prefix else source
    if not isinstance(data, dict):
        raise RailError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - known)
    if unknown:
        raise RailError(f"{source}: unknown field '{prefix}{unknown[0]}' (known: {', '.join(sorted(known))})")
    defaults = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    values = {
        key: _coerce(hints[key], _over_default(value, defaults[key]), source, f"{prefix}{key}")
        for key, value in data.items()
    }
    try:
        return cls(**values)
    except _FieldError as exc:
        raise RailError(f"{source}: field '{prefix}{exc.key}': {exc}") from None


def _over_default(value: Any, f: dataclasses.Field) -> Any:
    """A mapping given for a group whose default is a dataclass instance fills in the fields it leaves out from
    that instance, which may differ from the group's class defaults (ccil-kalman-ensemble's filter); a nested
    group does the same with its own default."""
    if not isinstance(value, dict) or f.default_factory is dataclasses.MISSING:
        return value
    default = f.default_factory()
    if not dataclasses.is_dataclass(default):
        return value
    return {**dataclasses.asdict(default), **value}  # a nested group given is merged by its own from_dict


def _coerce(hint: Any, value: Any, source: str, key: str) -> Any:
    origin, args = get_origin(hint), get_args(hint)
    if hint is Any:  # checked where it is used (e.g. a method's own settings)
        return value
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, source=source, prefix=f"{key}.")  # type: ignore[arg-type]
    if origin in (Union, types.UnionType):
        for option in args:
            try:
                return _coerce(option, value, source, key)
            except RailError:
                continue
        raise _type_error(source, key, hint, value)
    if origin is Literal:
        if value not in args:
            raise RailError(f"{source}: field '{key}': {value!r} is not one of {list(args)}")
        return value
    if origin is list:
        if not isinstance(value, list):
            raise _type_error(source, key, hint, value)
        return [_coerce(args[0], item, source, f"{key}[{i}]") for i, item in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise _type_error(source, key, hint, value)
        return {str(k): _coerce(args[1], v, source, f"{key}.{k}") for k, v in value.items()}
    if hint is type(None):
        if value is not None:
            raise _type_error(source, key, hint, value)
        return None
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint is int and isinstance(value, bool):
        raise _type_error(source, key, hint, value)
    if not isinstance(value, hint):
        raise _type_error(source, key, hint, value)
    return value


def _type_error(source: str, key: str, hint: Any, value: Any) -> RailError:
    name = getattr(hint, "__name__", str(hint))
    return RailError(f"{source}: field '{key}': expected {name}, got {value!r} ({type(value).__name__})")
