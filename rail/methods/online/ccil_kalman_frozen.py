"""ccil-kalman's policy deployed as it is, on its filter's estimates (issue 15, beyond the paper): the frozen
baseline of `ccil-kalman-online`, the same policy, filter, episode starts and noise draws (no `learner`)."""

START = "ccil-kalman"
DETECT = True
