"""The networks, densities and estimators rail fits: every process that trains imports this package."""

import torch

# Weights of dead ReLU units shrink under weight decay into subnormal floats, whose arithmetic x86 CPUs run
# about 7x slower (measured: a trained 3x256 dynamics model's update 14.1 ms against 2.0 ms flushed, and epochs
# of a grid's dynamics model slowing from 2 s to 16 s as training went on). Flushed to zero: no result changes
# beyond 1e-38.
torch.set_flush_denormal(True)
