"""ccil-kalman-posterior-pair's policy and filter deployed as they are (issue 15, beyond the paper): each step
the policy takes its mean action over one drawn antithetic pair of the filter's posterior points, as that
method's offline evaluation does, while κ, the records and a learner see the filter's estimate x̂ (the pair's
mean). The frozen baseline of `ccil-kalman-posterior-pair-online` (no `learner`)."""

START = "ccil-kalman-posterior-pair"
# [decision] the points' mean action, as offline (drawn actions on points are refused: build_run)
ACT = "mean"
DETECT = True
