"""The offline RAIL policy deployed as it is, acting with μ(s) (a control beyond the paper): its Δ to `frozen`,
the same policy, episode starts and noise draws with sampled actions, is what `online.act: sample` costs every
RAIL deployment before anything learns (no `learner`)."""

ACT = "mean"
DETECT = True
