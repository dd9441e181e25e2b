"""The offline RAIL policy deployed as it is: κ and the shifted flags are recorded, nothing learns (no
`learner`)."""

DETECT = True
