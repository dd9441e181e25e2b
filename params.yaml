# Every stage reads its own group. Each [decision] of SPEC.md is a named field.
envs: [Hopper-v5]   # the envs every stage's matrix runs over: Hopper-v5, HalfCheetah-v5, Walker2d-v5, Ant-v5

demos:
  source: auto          # auto (zoo where zoo.agents_dir has agents for the env, else train) | zoo | train | minari | d4rl
  seed: 0
  deterministic: false  # false: sample the demonstrators' stochastic policies, as D4RL did
  n_envs: 16            # envs stepped in lockstep, so the demonstrator runs on batches
  expert_episodes: 10   # D_E: the paper's realistic setting, 10 episodes (about 10k transitions)
  supplementary_transitions:   # D_S is the union of these tiers (0 leaves a tier out)
    medium-expert: 50000       # half medium, half expert rollouts
    medium: 50000
    medium-replay: 50000       # train source: the whole replay buffer up to the medium checkpoint instead
    random: 50000
  zoo:
    agents_dir: ../shared/agents   # an rl-baselines3-zoo folder; referenced, never copied
    expert: auto        # auto = the agent with the best measured return, or an algo name (tqc, ppo, a2c, ars, ...)
    medium: auto        # auto = the agent whose return is nearest 1/3 of the expert's (D4RL's definition)
    probe_episodes: 2   # episodes per agent to measure its return
  train:
    total_steps: 100000     # SAC steps; about 60 steps/s on one core here
    learning_starts: 10000
    checkpoints: 10
    eval_episodes: 3
  imports: {}           # source minari / d4rl: {ENV: {TIER: path}}, e.g. {Hopper-v5: {expert: data/raw/hopper-expert.hdf5}}
