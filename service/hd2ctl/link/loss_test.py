"""A sequential test for heavy packet loss: Page's CUSUM of the log-likelihood ratio.

The watchdogs detect silence (no packet for 0.1 s); heavy but independent loss starves neither
(at 50 % each way, 0.1 s of silence at a 3 ms period has probability 0.5^33). A window average
can tell 50 % from 20 % only over a long window (the 2 s one needed ~1.4 s). The CUSUM decides
as soon as the evidence suffices (docs/link.md §2.1):

* each packet that was due is lost (``L``) or received (``R``), independently with probability
  ``p`` (Bernoulli, the model behind the test; bursts only make it decide sooner);
* H0: ``p = p0`` (the loss the loop must run through), H1: ``p = p1`` (the loss that must stop
  the robot);
* per packet the log-likelihood ratio is ``a = ln(p1/p0)`` for a loss and
  ``b = ln((1-p1)/(1-p0)) < 0`` for an arrival;
* ``S <- max(0, S + a*lost + b*received)``; H1 is decided when ``S >= h`` (nats).

With ``p0 = 0.2``, ``p1 = 0.5``, ``h = 30``: ``a = 0.916``, ``b = -0.470``; at 50 % loss ``S``
grows by 0.223 per packet, so it decides after about 135 packets (0.4 s at 3 ms); at 20 %
it falls by 0.192 per packet and its mean time to a false alarm is at least ``e^h``
packets (Lorden's bound for a CUSUM of likelihood ratios), centuries at 3 ms; a run of lost
packets decides after ``h / a = 33`` of them, about the 0.1 s after which the link is LOST
anyway.

``S`` is capped at ``2 h`` so that, once the loss ends, it falls below ``h`` within
``h / |b|`` received packets (64) instead of paying back a long episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class LossTestConfig:
    """The two loss rates the test tells apart and the evidence it needs.

    Attributes:
        tolerated: p0, the loss (fraction) the loop must run through.
        fault: p1, the loss (fraction) that must stop the robot; ``p0 < p1 < 1``.
        evidence: h, the log-likelihood ratio (nats) at which p1 is decided.
    """

    tolerated: float = 0.2
    fault: float = 0.5
    evidence: float = 30.0

    def __post_init__(self) -> None:
        if not (0.0 < self.tolerated < self.fault < 1.0):
            raise ValueError(
                "LossTestConfig needs 0 < tolerated < fault < 1, got "
                f"tolerated={self.tolerated!r}, fault={self.fault!r}"
            )
        if not (math.isfinite(self.evidence) and self.evidence > 0):
            raise ValueError(f"LossTestConfig.evidence must be > 0, got {self.evidence!r}")

    @property
    def per_loss(self) -> float:
        """a = ln(p1/p0), nats added by one lost packet."""
        return math.log(self.fault / self.tolerated)

    @property
    def per_arrival(self) -> float:
        """b = ln((1-p1)/(1-p0)) < 0, nats added by one received packet."""
        return math.log((1.0 - self.fault) / (1.0 - self.tolerated))


class LossCusum:
    """Page's CUSUM for one direction of the link (see the module docstring). Pure: no clock."""

    def __init__(self, config: LossTestConfig | None = None) -> None:
        self.config = config if config is not None else LossTestConfig()
        self._a = self.config.per_loss
        self._b = self.config.per_arrival
        self._cap = 2.0 * self.config.evidence
        self._s = 0.0

    @property
    def statistic(self) -> float:
        """S, the evidence for p1 now (nats, in [0, 2h])."""
        return self._s

    @property
    def decided(self) -> bool:
        """True while the loss is heavy: S >= h."""
        return self._s >= self.config.evidence

    def update(self, lost: int, received: int) -> bool:
        """Account for ``lost`` and ``received`` packets (a negative ``lost`` takes back
        losses that a late packet has since filled); returns :attr:`decided`."""
        s = self._s + self._a * lost + self._b * received
        self._s = min(self._cap, max(0.0, s))
        return self._s >= self.config.evidence

    def reset(self) -> None:
        """Forget the evidence (the peer restarted: a new sequence)."""
        self._s = 0.0
