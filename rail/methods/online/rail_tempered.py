"""RAIL online acting with tempered actions μ(s) + τ·σ(s)·ε (τ = `online.temperature`; a method beyond the
paper): RAIL's learner, exploring a fraction of its policy's spread, so that weighted BC still has actions
around μ(s) to weigh while deployment pays less of what sampling costs (see `frozen-mean`)."""

from rail.methods.online.rail import DETECT, learner

ACT = "tempered"

__all__ = ["ACT", "DETECT", "learner"]
