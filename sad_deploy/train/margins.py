"""Spike-margin regulariser: keep thresholded values away from the firing threshold.

A trained SAD is chaotic in float32: a spike whose input sits within rounding distance of its
threshold flips under any change of summation order (BN folding, another runtime, integer
weights), and every flip moves the inputs of thousands of downstream neurons. On the shipped
tiny model, relative weight noise of 1e-6 flipped 12 % of the present-distribution spikes. The
penalty below is the mean, over every thresholded value x = input - threshold seen during one
training step, of ``relu(1 - |x| / width)``: 1 at the threshold, 0 beyond ``width``. Its
gradient pushes each value away from the threshold on the side it is already on, so rates stay
where the task puts them while the density of near-ties falls.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

from sad_deploy.errors import ConfigError, DataError
from sad_deploy.sad.neurons import SPIKE_OBSERVERS


class MarginPenalty:
    """Collects ``mean(relu(1 - |x| / width))`` of each thresholded tensor of one step."""

    def __init__(self, width: float) -> None:
        if width <= 0:
            raise ConfigError(f"spike-margin width must be positive, got {width}")
        self.width = width
        self.terms: list[torch.Tensor] = []

    def observe(self, x: torch.Tensor) -> None:
        """Record one thresholded tensor (called by ``spike_fn``)."""
        self.terms.append(torch.relu(1.0 - x.abs() / self.width).mean())

    def value(self) -> torch.Tensor:
        """The mean over the recorded tensors, each tensor weighing the same."""
        if not self.terms:
            raise DataError(
                "the spike-margin penalty saw no thresholded value; run the forward pass inside "
                "spike_margins() with autograd enabled"
            )
        return torch.stack(self.terms).mean()


@contextmanager
def spike_margins(width: float) -> Iterator[MarginPenalty]:
    """Within the block, every spike function that autograd records feeds the penalty."""
    penalty = MarginPenalty(width)
    SPIKE_OBSERVERS.append(penalty.observe)
    try:
        yield penalty
    finally:
        SPIKE_OBSERVERS.remove(penalty.observe)
