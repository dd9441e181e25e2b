"""ccil-kalman's policy deployed as it is, on its filter's estimates (issue 15, beyond the paper): the frozen
baseline of `ccil-kalman-online`, the same policy, filter, episode starts and noise draws (no `learner`)."""

START = "ccil-kalman"
ACT = "mean"  # [decision] its policy does not learn: it acts as ccil-kalman's offline evaluation does, with μ(s)
DETECT = True
