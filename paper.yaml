# The paper grid: `make paper` (rail paper) fills it and writes reports/paper.md. Every setting not here
# (demos, density, discriminator, policy, evaluate) comes from params.yaml, so a cell here is what
# `make run` would compute for the same env, method and seeds. Results accumulate in `results` (git):
# a cell whose resolved configuration already has a result there is not recomputed.
envs: [Hopper-v5, HalfCheetah-v5, Walker2d-v5, Ant-v5]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]   # the paper's 10 runs per cell
seeds_per_cell: 5                        # seeds stacked in one model and one task
seeds_per_cell_of:                       # env -> method -> seeds per cell where a 5-seed task outlasts a sitting
  Ant-v5: {stable-bc: 1}                 # ≈ 2.7 h per 5-seed block on one AMD EPYC core; one seed ≈ 40 min
methods: [bc-expert, bc-all, iswbc, iswbc-sample, rail, rail-filter, ccil, dwbc, stable-bc, bc-kalman, ccil-kalman, ccil-kalman-ensemble, ccil-kalman-replay, ccil-kalman-sim, bc-kalman-posterior, ccil-kalman-posterior, ccil-kalman-posterior-pair, ccil-kalman-ensemble-posterior, bc-history, bc-history-one, bc-history-long, bc-history-narrow, bc-history-clean]   # modules of rail/methods/offline (NAME-WEIGHTING rows too)
# iswbc-sample: ISWBC's discriminator with minibatches drawn ∝ w, to tell its weighting apart from its weights
# bc-kalman, ccil-kalman (options beyond the paper, issue 15): bc-expert's / CCIL's policy acting on a Kalman
# estimate of the state (docs/kalman.md); ccil-kalman-replay: ccil-kalman's policy trained also on the filter's
# estimates along noisy replays of D_E; ccil-kalman-ensemble: every seed the mean action of 5 ccil-kalman policies
# ccil-kalman-sim: ccil-kalman with the env's simulator as the filter's process model (a known robot model)
# bc-kalman-posterior, ccil-kalman-posterior: bc-kalman / ccil-kalman acting with the mean action over the
# filter's posterior (its cubature points) instead of the action at its estimate
# ccil-kalman-posterior-pair: the same average from one antithetic pair of drawn points per step (2 policy
# evaluations instead of 2d: an online step's budget)
# ccil-kalman-ensemble-posterior: ccil-kalman-ensemble's 5 policies per seed acting by ccil-kalman-posterior's rule
# (its filter and spread): the mean action over the members and the cubature points
# bc-history (issue 15, estimator vs history policy): BC of a policy on the window of its 8 last noisy observations
# and 7 past actions, trained under raw noise of s ~ U[0, 0.25]; -one / -long: a window of 1 / 16; -narrow: s ~ U[0, 0.1];
# -clean: no noise
reference: bc-expert                     # every seed-paired difference is taken to it
ablations:                               # method: variants lacking or replacing a piece of it (seed-paired tables)
  bc-history: [bc-history-one, bc-history-long, bc-history-narrow, bc-history-clean, bc-kalman]   # window, σ range, the estimator
  # ccil-kalman-sim differs in two: the robot's model, and acting on x̂
  ccil-kalman-posterior: [ccil-kalman, bc-kalman-posterior, ccil-kalman-posterior-pair, ccil-kalman-sim, ccil]
  ccil-kalman-ensemble-posterior: [ccil-kalman-posterior, ccil-kalman-ensemble]   # the members, the rule
coverage:                                # the paper's two coverage tables (σ = 0.05, 0.2): method with D_S = these tiers
  method: rail
  sets:
    ME: [medium-expert]
    ME+M: [medium-expert, medium]
    ME+M+MR: [medium-expert, medium, medium-replay]
    ME+M+MR+R: [medium-expert, medium, medium-replay, random]   # = the main grid's data
discriminator_sizes:                     # the paper's discriminator figure: held-out loss over training
  expert_episodes: [2, 10, 100]          # D_E sizes (≈ 1k / 10k / 100k transitions in training after the hold-out)
  methods: [rail, iswbc]
  seeds: [0, 1, 2]
tsne:                                    # the paper's t-SNE figure of expert vs supplementary states
  states_per_side: 1000
  perplexity: 30.0
  seed: 0
online:                                  # the paper's online comparison; other settings: params.yaml `online`
  methods: [rail, rail-noutm, bc-online, frozen, frozen-mean, rail-tempered, frozen-tempered, bi, gail, ccil-kalman-frozen, ccil-kalman-online, ccil-kalman-posterior-pair-frozen, ccil-kalman-posterior-pair-online, ccil-kalman-select]   # each from its START method's offline policy of the same seed (rail's unless named)
  # frozen-mean (a control beyond the paper): frozen acting with μ(s), so its Δ frozen is what sampled actions cost
  # rail-tempered / frozen-tempered (beyond the paper): rail / frozen acting with μ(s) + τ·σ(s)·ε (params.yaml online.temperature)
  # ccil-kalman-frozen / -online (issue 15, beyond the paper): ccil-kalman's policy and filter, the filter's process
  # model frozen / learning from the run's own estimates after each episode (docs/kalman.md)
  # ccil-kalman-posterior-pair-frozen / -online (issue 15): the same on one drawn pair of the posterior's points per step
  sigmas: [0.1, 0.2]
  noise_spaces: [raw, std]               # both online tables, the headline first (params.yaml online.noise_space is make run's)
  stability_ema: 0.3                     # α of the learning-stability table's EMA (the paper does not say)
results: results/paper
cache: data/grid                         # each node's unversioned copy of the data sets it built
