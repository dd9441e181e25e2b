# Every stage reads its own group. Each [decision] of SPEC.md is a named field.
envs: [Hopper-v5]   # the envs every stage's matrix runs over: Hopper-v5, HalfCheetah-v5, Walker2d-v5, Ant-v5
seeds: [0, 1, 2]    # models per method, trained together as one stacked model

demos:
  source: auto          # every tier not in tier_sources: auto (zoo where zoo.agents_dir has agents for the env, else train) | zoo | train | minari | d4rl
  preset: none          # d4rl-paper: the paper's recipe, every tier from a D4RL file in imports (README "Your own data")
  seed: 0
  deterministic: false  # false: sample the demonstrators' stochastic policies, as D4RL did
  n_envs: 16            # envs stepped in lockstep, so the demonstrator runs on batches
  expert_episodes: 10   # D_E: the paper's realistic setting, 10 episodes (about 10k transitions); of a file, its first 10
  supplementary_transitions:   # D_S is the union of these tiers, each exactly this size (0 leaves a tier out);
                               # an imported file is subsampled to it (seeded whole episodes, the last one cut)
    medium-expert: 50000       # half medium, half expert rollouts
    medium: 50000
    medium-replay: 50000       # train source: the whole replay buffer up to the medium checkpoint instead
    random: 50000
  zoo:
    agents_dir: ../shared/agents   # an rl-baselines3-zoo folder; referenced, never copied
    expert: auto        # auto = the agent with the best measured return, or an algo name (tqc, ppo, a2c, ars, ...)
    medium: auto        # auto = the agent whose return is nearest 1/3 of the expert's (D4RL's definition), or an algo,
                        # or noisy-expert: the expert with N(0, noisy_expert_std^2) action noise (a folder with one agent)
    noisy_expert_std: 0.3   # Hopper tqc 3062 -> 833 (about 1/3); HalfCheetah needs 0.5 (11519 -> 3927)
    probe_episodes: 5   # episodes per agent; roles use the median return (robust to one fall)
  train:
    total_steps: 50000      # SAC steps; about 60 steps/s on one core here (~14 min)
    learning_starts: 10000
    checkpoints: 10
    eval_episodes: 3
  tier_sources: {}      # {ENV: {TIER: zoo | train | minari | d4rl}} overrides source, e.g. {Hopper-v5: {expert: d4rl}}
  imports: {}           # {ENV: {TIER: path}} for every tier from minari / d4rl, e.g. {Hopper-v5: {expert: data/raw/hopper-expert-v2.hdf5}}
  verify_imports: true  # step 20 sampled transitions of every imported file in the env; a file from another robot stops here

density:
  holdout_fraction: 0.2     # whole episodes per tier held out for measurement; models train on the rest
  components: [32]          # GMM K (full covariance, z-scored states); several values = lowest BIC wins;
                            # 32 is BIC's choice among 2 / 8 / 32 (reports/ablations.md)
  reg_covar: 1.0e-4
  max_fit_states: 50000     # GMMs are fit on a seeded subsample
  helper_steps: 10000       # BC updates of each helper policy
  helper_log_std_min: -5.0  # [decision] floor of the helpers' log std (eta saturation, SPEC pitfalls)
  inclusion_alpha: 0.5      # [decision] P_X(s) = min(1, F_X(log p_X(s)) / alpha)
  seed: 0

discriminator:
  methods: [rail, iswbc]
  steps: 20000
  batch_size: 64
  lr: 5.0e-4
  hidden: [256, 256, 256]
  clip: 0.01                # d clipped to [0.01, 0.99]
  lambda_warm_steps: 10000  # lambda(t) = 1 up to here, then 1/(1 + ln(t - 9999))
  supp_weight: one          # [decision] c in L_disc: one (ISWBC form) | density_ratio (p_S/p_E, clipped)
  supp_weight_max: 10.0
  iswbc_grad_penalty: 1.0
  log_every: 500

policy:
  methods: [bc-expert, bc-all, iswbc, rail, rail-multiply, rail-normalize, rail-capped, rail-filter]   # NAME-WEIGHTING: rail with another weighting
  weighting: sample         # [decision] how w = d/(1-d) enters BC: multiply | normalize | sample | capped | filter
  weight_cap: 10.0          # capped (an option, not the paper): minibatches drawn in proportion to min(w, cap)
  filter_d: 0.5             # filter (an option, not the paper): minibatches drawn uniformly from the rows with d > filter_d
  steps: 30000
  batch_size: 64
  lr: 5.0e-4
  hidden: [256, 256, 256, 256, 256]
  log_std_min: -5.0
  log_std_max: 2.0
  log_every: 1000
  precision: float32        # bfloat16 (an option, not the paper): matmuls under CPU autocast, faster for many seeds

evaluate:
  sigmas: [0.0, 0.05, 0.1, 0.2]
  noise_spaces: [raw, std]  # [decision] raw: N(0, sigma^2) as the paper writes it, the headline (first table);
                            # std: N(0, (sigma*std_i)^2) with std_i over D_O, the second
  episodes: 10              # per seed and cell
  seed: 1000                # evaluation episodes and noise draws, the same for every method

online:
  methods: [rail, rail-noutm, bc-online, frozen, bi, gail]   # modules of rail/methods/online; all start from the offline rail policy (and discriminator)
  sigmas: [0.1]
  seeds: [0, 1, 2]          # offline seeds deployed, one run each (must be among 'seeds')
  noise_space: raw          # [decision] the headline protocol, as evaluate.noise_spaces
  episodes: 20              # lifelong: the policy and discriminator carry over between episodes
  act: sample               # [decision] a ~ pi(.|s); with mu(s) weighted BC would clone its own mean (no signal)
  temperature: 0.25         # [decision] tau of "tempered" actions mu(s) + tau*sigma(s)*eps (rail-tempered, frozen-tempered); set before any run, not swept
  kappa_threshold: 0.4      # kappa_TH, the paper's grid-search optimum
  kappa_combine: mean       # [decision] kappa = mean(P_E, P_S) (the paper) | max
  n_ds: 20                  # consecutive shifted steps that trigger an update
  buffer_size: 20000        # [decision] D_X keeps all shifted experience, a FIFO capped here
  disc_steps: 20            # L_on gradient steps per update
  policy_steps: 20          # weighted-BC gradient steps per update
  batch_size: 64
  lr: 5.0e-4
  offline_share: 0.5        # [decision] share of D_O in each BC batch, the rest from D_X
  pool_size: 2048           # D_X rows scored by d per update, resampled in proportion to w
  seed: 2000                # episode starts and noise draws, the same for every method

kappa_sweep:
  thresholds: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
  sigma: 0.1
  seed: 0                   # the offline seed deployed
  episodes: 5

methods: {}   # settings of offline methods that have their own (a Settings class in rail/methods/offline/NAME.py): {NAME: {field: value}}
online_methods: {}   # the same for online methods (rail/methods/online/NAME.py)
