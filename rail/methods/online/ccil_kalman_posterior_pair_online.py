"""`ccil-kalman-online`'s update on ccil-kalman-posterior-pair's deployment (issue 15, beyond the paper): the
filter's process model learns from the run's own estimates after every episode, and the policy acts on one
drawn antithetic pair of the posterior's points each step. Whether a model that moves helps a policy that
averages over the filter's uncertainty, where it did not help one acting on x̂ alone (docs/kalman.md)."""

from rail.methods.online.ccil_kalman_online import Settings, learner

__all__ = ["Settings", "learner"]

START = "ccil-kalman-posterior-pair"
ACT = "mean"  # [decision] as ccil-kalman-posterior-pair-frozen, its baseline
DETECT = True
