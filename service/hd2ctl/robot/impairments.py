"""Network impairments for one direction of the emulated WiFi link (docs/link.md §4).

:class:`ImpairedChannel` is pure: no sockets, no clock. The caller hands it datagrams with
``submit(item, now)`` and collects the ones whose delivery time has come with ``due(now)``.
Every random draw comes from the channel's own seeded :class:`numpy.random.Generator`, so a
run with the same seed, the same submissions and the same times is the same run.

Models, applied to each submitted datagram in this order (all times in seconds):

1. blackout: while a scheduled window ``[start, start + duration)`` or the immediate switch
   (:meth:`ImpairedChannel.set_blackout`) is active, the datagram is dropped. A datagram in
   flight whose delivery time falls in a blackout is dropped too (the link is down).
2. Gilbert-Elliott burst loss: a two-state Markov chain (Good, Bad) steps once per datagram,
   Good -> Bad with probability ``burst_p``, Bad -> Good with ``burst_r``; the datagram is then
   lost with probability ``burst_loss_good`` or ``burst_loss_bad`` (0 and 1 by default: the
   simple Gilbert model, mean burst length ``1 / burst_r``, stationary loss
   ``burst_p / (burst_p + burst_r)``).
3. Bernoulli loss: lost with probability ``loss``, independently.
4. delay: ``delay_s + U(-jitter_s, +jitter_s)``, at least 0. The queue is FIFO: a datagram
   never overtakes the one submitted before it (delivery time = max(own, previous)), so jitter
   alone does not reorder; the mean delay then grows a little when the jitter exceeds the
   spacing of the datagrams.
5. reordering: with probability ``reorder`` the datagram is held ``reorder_delay_s`` longer
   and leaves the FIFO, so the datagrams sent after it overtake it.
6. duplication: with probability ``duplicate`` a second copy is delivered right after it.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Generic, TypeVar

import numpy as np

T = TypeVar("T")

_PROBABILITIES = (
    "loss",
    "burst_p",
    "burst_r",
    "burst_loss_good",
    "burst_loss_bad",
    "duplicate",
    "reorder",
)
_DURATIONS = ("delay_s", "jitter_s", "reorder_delay_s")


class ImpairmentConfigError(ValueError):
    """An impairment parameter is out of range; the message names it and its bound."""


@dataclass(frozen=True, slots=True)
class ImpairmentConfig:
    """Impairments of one direction. Times in seconds, probabilities in [0, 1].

    Attributes:
        delay_s: fixed one-way delay, s.
        jitter_s: half-width of the uniform delay variation, s.
        loss: Bernoulli loss probability per datagram.
        burst_p: Gilbert-Elliott Good -> Bad transition probability per datagram (0 = off).
        burst_r: Gilbert-Elliott Bad -> Good transition probability per datagram.
        burst_loss_good: loss probability in the Good state.
        burst_loss_bad: loss probability in the Bad state.
        duplicate: probability that a datagram is delivered twice.
        reorder: probability that a datagram is held back and overtaken.
        reorder_delay_s: extra delay of a held-back datagram, s.
        blackouts: scheduled outages, pairs ``(start_s, duration_s)`` on the caller's clock.
    """

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    burst_p: float = 0.0
    burst_r: float = 1.0
    burst_loss_good: float = 0.0
    burst_loss_bad: float = 1.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.010
    blackouts: tuple[tuple[float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        for name in _PROBABILITIES:
            value = _number(self, name)
            if not 0.0 <= value <= 1.0:
                raise ImpairmentConfigError(f"{name} must be in [0, 1], got {value!r}")
        for name in _DURATIONS:
            value = _number(self, name)
            if not value >= 0.0:
                raise ImpairmentConfigError(f"{name} must be >= 0 s, got {value!r}")
        windows: list[tuple[float, float]] = []
        for window in self.blackouts:
            try:
                start, duration = (float(v) for v in window)
            except (TypeError, ValueError) as exc:
                raise ImpairmentConfigError(
                    f"blackouts entries must be (start_s, duration_s), got {window!r}"
                ) from exc
            if not (math.isfinite(start) and math.isfinite(duration) and duration > 0.0):
                raise ImpairmentConfigError(
                    f"blackout needs a finite start and a duration > 0 s, got {window!r}"
                )
            windows.append((start, duration))
        object.__setattr__(self, "blackouts", tuple(sorted(windows)))

    @property
    def is_transparent(self) -> bool:
        """True when the channel delivers everything at once, unchanged."""
        return self == ImpairmentConfig()

    def with_blackout(self, start_s: float, duration_s: float) -> ImpairmentConfig:
        """A copy with one more scheduled blackout window."""
        return replace(self, blackouts=(*self.blackouts, (start_s, duration_s)))

    def updated(self, changes: Mapping[str, Any]) -> ImpairmentConfig:
        """A validated copy with ``changes`` applied; unknown keys are an error naming them."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ImpairmentConfigError(
                f"unknown impairment {unknown[0]!r} (known: {', '.join(sorted(known))})"
            )
        values = dict(changes)
        if "blackouts" in values:
            values["blackouts"] = _windows(values["blackouts"])
        try:
            return replace(self, **values)
        except TypeError as exc:  # a wrong type that replace() itself rejects
            raise ImpairmentConfigError(str(exc)) from exc

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (blackouts as lists)."""
        d = asdict(self)
        d["blackouts"] = [list(w) for w in self.blackouts]
        return d


def _number(cfg: ImpairmentConfig, name: str) -> float:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ImpairmentConfigError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ImpairmentConfigError(f"{name} must be finite, got {value!r}")
    object.__setattr__(cfg, name, float(value))
    return float(value)


def _windows(value: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, Iterable) or isinstance(value, str | bytes):
        raise ImpairmentConfigError(
            f"blackouts must be a list of [start_s, duration_s], got {value!r}"
        )
    return tuple(tuple(w) for w in value)


@dataclass(frozen=True, slots=True)
class ChannelStats:
    """Counters of one channel since it was made (datagrams)."""

    submitted: int = 0
    delivered: int = 0
    dropped_loss: int = 0
    dropped_burst: int = 0
    dropped_blackout: int = 0
    duplicated: int = 0
    reordered: int = 0
    in_flight: int = 0

    @property
    def dropped(self) -> int:
        return self.dropped_loss + self.dropped_burst + self.dropped_blackout

    def as_dict(self) -> dict[str, int]:
        d = asdict(self)
        d["dropped"] = self.dropped
        return d


class ImpairedChannel(Generic[T]):
    """One direction of an impaired link: ``submit(item, now)`` in, ``due(now)`` out.

    Args:
        config: the impairments; change them at any time with :meth:`configure` (datagrams
            already in flight keep their delivery times).
        rng: the random source; a seed or a Generator. Use a separate one per direction.
    """

    def __init__(
        self,
        config: ImpairmentConfig | None = None,
        *,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        self._config = config if config is not None else ImpairmentConfig()
        self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._heap: list[tuple[float, int, T]] = []
        self._order = 0  # tie-breaker: equal delivery times leave in submission order
        self._fifo_tail = -math.inf  # delivery time of the last in-order datagram
        self._bad = False  # Gilbert-Elliott state
        self._blackout_now = False
        self._submitted = 0
        self._delivered = 0
        self._lost = 0
        self._burst_lost = 0
        self._blackout_lost = 0
        self._duplicated = 0
        self._reordered = 0

    @property
    def config(self) -> ImpairmentConfig:
        return self._config

    def configure(self, config: ImpairmentConfig) -> None:
        """Replace the impairments from now on."""
        self._config = config

    def set_blackout(self, on: bool) -> None:
        """Switch the immediate blackout on or off (independent of the scheduled windows)."""
        self._blackout_now = bool(on)

    @property
    def blackout_switch(self) -> bool:
        """The state of the immediate blackout switch."""
        return self._blackout_now

    def in_blackout(self, now: float) -> bool:
        """True when the link is down at ``now`` (switch on or inside a scheduled window)."""
        if self._blackout_now:
            return True
        return any(start <= now < start + dur for start, dur in self._config.blackouts)

    def submit(self, item: T, now: float) -> None:
        """Hand one datagram to the channel at time ``now`` (s)."""
        cfg = self._config
        rng = self._rng
        self._submitted += 1
        if self.in_blackout(now):
            self._blackout_lost += 1
            return
        if cfg.burst_p > 0.0:
            u = rng.random()
            self._bad = (u >= cfg.burst_r) if self._bad else (u < cfg.burst_p)
            p_lose = cfg.burst_loss_bad if self._bad else cfg.burst_loss_good
            if p_lose > 0.0 and rng.random() < p_lose:
                self._burst_lost += 1
                return
        if cfg.loss > 0.0 and rng.random() < cfg.loss:
            self._lost += 1
            return
        delay = cfg.delay_s
        if cfg.jitter_s > 0.0:
            delay = max(0.0, delay + cfg.jitter_s * (2.0 * rng.random() - 1.0))
        when = now + delay
        if cfg.reorder > 0.0 and rng.random() < cfg.reorder:
            when += cfg.reorder_delay_s
            self._reordered += 1
        else:
            when = max(when, self._fifo_tail)
            self._fifo_tail = when
        self._push(when, item)
        if cfg.duplicate > 0.0 and rng.random() < cfg.duplicate:
            self._duplicated += 1
            self._push(when, item)

    def _push(self, when: float, item: T) -> None:
        heapq.heappush(self._heap, (when, self._order, item))
        self._order += 1

    def next_due(self) -> float | None:
        """The earliest delivery time in flight (s), or None when nothing is in flight."""
        return self._heap[0][0] if self._heap else None

    def due(self, now: float) -> list[T]:
        """The datagrams whose delivery time is <= ``now``, in delivery order."""
        out: list[T] = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            when, _, item = heapq.heappop(heap)
            if self.in_blackout(when):
                self._blackout_lost += 1
                continue
            out.append(item)
        self._delivered += len(out)
        return out

    def clear(self) -> None:
        """Forget the datagrams in flight (they are not counted as delivered)."""
        self._heap.clear()
        self._fifo_tail = -math.inf

    @property
    def stats(self) -> ChannelStats:
        return ChannelStats(
            submitted=self._submitted,
            delivered=self._delivered,
            dropped_loss=self._lost,
            dropped_burst=self._burst_lost,
            dropped_blackout=self._blackout_lost,
            duplicated=self._duplicated,
            reordered=self._reordered,
            in_flight=len(self._heap),
        )
