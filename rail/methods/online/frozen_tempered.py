"""The offline RAIL policy deployed as it is, acting with tempered actions μ(s) + τ·σ(s)·ε (τ =
`online.temperature`; a control beyond the paper): `rail-tempered`'s baseline; its Δ to `frozen` (τ = 1) is what
full sampling costs over tempered sampling (no `learner`)."""

ACT = "tempered"
DETECT = True
