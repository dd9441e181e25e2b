from __future__ import annotations

from pathlib import Path

import pytest

from rail.config import Params, load_params
from rail.errors import RailError
from tests.conftest import REPO


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(text)
    return path


def test_shipped_params_load_and_match_the_documented_defaults() -> None:
    """params.yaml states every default (DVC tracks and interpolates only what the file holds)."""
    params = load_params(REPO / "params.yaml")
    defaults = Params()
    assert params.demos == defaults.demos and params.density == defaults.density
    assert params.discriminator == defaults.discriminator and params.evaluate == defaults.evaluate
    assert (
        params.policy.methods[:4] == defaults.policy.methods
    )  # plus the weighting rows of the shipped table


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("envs: [Hopper-v5]\ndemos: {n_envs: two}\n", "field 'demos.n_envs': expected int, got 'two'"),
        ("envs: [Hopper-v5]\ndemos: {seeds: 1}\n", "unknown field 'demos.seeds'"),
        ("envs: [Hopper-v5]\ndemos: {source: hub}\n", "field 'demos.source': 'hub' is not one of"),
        ("envs: [Pong-v5]\n", "field 'envs': unknown env 'Pong-v5'"),
        (
            "envs: [Hopper-v5]\ndemos: {supplementary_transitions: {expert-ish: 5}}\n",
            "field 'demos.supplementary_transitions.expert-ish': unknown tier",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {train: {total_steps: 10, learning_starts: 20}}\n",
            "field 'demos.train.learning_starts': must be in [0, total_steps)",
        ),
        ("envs: [Hopper-v5]\ndemos: {deterministic: 1}\n", "field 'demos.deterministic': expected bool"),
        ("envs: Hopper-v5\n", "field 'envs': expected list"),
        ("envs: []\n", "field 'envs': must list at least one env"),
        ("foo: 1\nenvs: [Hopper-v5]\n", "unknown field 'foo'"),
        ("envs: [Hopper-v5]\npolicy: {steps: 0}\n", "field 'policy.steps'"),
        ("envs: [Hopper-v5\n", "not valid YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
        ("", "empty; it must hold every group"),
        (
            "envs: [Hopper-v5]\ndiscriminator: {methods: [iswbc]}\npolicy: {methods: [rail-filter]}\n",
            "field 'policy.methods': 'rail-filter' needs the 'rail' discriminator",
        ),
        (
            "envs: [Hopper-v5]\npolicy: {methods: [bc-expert]}\n",
            "field 'online.methods': online runs start from the offline 'rail' policy",
        ),
        (
            "envs: [Hopper-v5]\ndiscriminator: {steps: 5000}\n",  # the default warm-up is 10000
            "field 'discriminator.lambda_warm_steps': must be in [0, steps = 5000]",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {tier_sources: {Hopper-v5: {expert: d4rl}}}\n",
            "field 'demos.imports.Hopper-v5.expert': tier expert comes from a d4rl file "
            "(demos.tier_sources.Hopper-v5.expert) but has no path here",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {source: minari, imports: {Hopper-v5: {expert: a}}}\n",
            "field 'demos.imports.Hopper-v5.medium-expert': tier medium-expert comes from a minari file "
            "(demos.source) but has no path here: add one, or set demos.supplementary_transitions.medium-expert: 0",
        ),
        (
            "envs: [Walker2d-v5]\ndemos: {source: d4rl, supplementary_transitions: {}, imports: {Hopper-v5: {expert: a}}}\n",
            "field 'demos.imports.Walker2d-v5.expert'",  # an env that is run, without its files
        ),
        (
            "envs: [Hopper-v5]\ndemos: {tier_sources: {Hopper-v6: {expert: d4rl}}}\n",
            "field 'demos.tier_sources.Hopper-v6': unknown env",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {tier_sources: {Hopper-v5: {expret: d4rl}}}\n",
            "field 'demos.tier_sources.Hopper-v5.expret': unknown tier",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {tier_sources: {Hopper-v5: {expert: hub}}}\n",
            "field 'demos.tier_sources.Hopper-v5.expert': 'hub' is not one of",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {imports: {Hopper-v5: {random: r.hdf5}}}\n",
            "field 'demos.imports.Hopper-v5.random': tier random comes from auto (demos.source), so this path "
            "would be ignored",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {supplementary_transitions: {random: 10}, "
            "tier_sources: {Hopper-v5: {medium: zoo}}}\n",
            "field 'demos.tier_sources.Hopper-v5.medium': the tier is left out",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {preset: d4rl-paper, source: zoo}\n",
            "field 'demos.preset': d4rl-paper reads every tier from a D4RL file",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {preset: d4rl-paper, expert_episodes: 5}\n",
            "field 'demos.expert_episodes': the d4rl-paper preset takes the first 10 episodes",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {preset: d4rl-paper, supplementary_transitions: {random: 5}}\n",
            "field 'demos.supplementary_transitions.medium-expert': the d4rl-paper preset mixes all four",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {preset: d4rl-paper, imports: {Hopper-v5: {expert: e.hdf5}}}\n",
            "field 'demos.imports.Hopper-v5.medium-expert': tier medium-expert comes from a d4rl file",
        ),
        (
            "envs: [Hopper-v5]\ndemos: {zoo: {expert: tqc, medium: tqc}}\n",
            "field 'demos.zoo.medium': names the expert's agent (tqc) too",
        ),
    ],
)
def test_bad_params_name_the_file_and_the_field(tmp_path: Path, text: str, expected: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(RailError) as err:
        load_params(path)
    assert str(path) in str(err.value)
    assert expected in str(err.value)


def test_missing_params_file_says_where_to_run(tmp_path: Path) -> None:
    with pytest.raises(RailError, match="file not found"):
        load_params(tmp_path / "nope.yaml")


def test_tier_plan_mixes_sources_and_leaves_out_empty_tiers() -> None:
    from rail.config import DemosConfig

    cfg = DemosConfig(
        supplementary_transitions={"medium": 10, "random": 0},
        tier_sources={"Hopper-v5": {"expert": "d4rl"}},
        imports={"Hopper-v5": {"expert": "e.hdf5", "random": "ignored because its size is 0.hdf5"}},
    )
    assert cfg.tier_plan("Hopper-v5") == {"expert": "d4rl", "medium": "auto"}
    assert cfg.tier_plan("Ant-v5") == {"expert": "auto", "medium": "auto"}


def test_a_partial_group_of_a_methods_settings_keeps_the_rest_of_its_default() -> None:
    from rail.methods.offline import method_settings

    ensemble = method_settings(
        "ccil-kalman-ensemble", {"ccil-kalman-ensemble": {"kalman": {"min_rate": 0.05}}}
    )
    assert ensemble.kalman.min_rate == 0.05 and ensemble.kalman.process_noise_scale == 32.0  # its own default
    kalman = method_settings("bc-kalman", {"bc-kalman": {"dynamics": {"epochs": 40}}})
    assert kalman.dynamics.epochs == 40 and kalman.dynamics.data == "all"  # the filter's model, not CCIL's


def test_an_online_method_from_another_offline_policy_is_for_the_paper_grid_only(tmp_path: Path) -> None:
    path = write(tmp_path, "online: {methods: [ccil-kalman-online]}\n")
    with pytest.raises(RailError, match=r"params.yaml: field 'online.methods': 'ccil-kalman-online' deploys"):
        load_params(path)
