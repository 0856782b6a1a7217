"""The MEC → vehicle radio link as simulated (:class:`SimulatedLink`): each message is delayed
by a latency drawn uniformly from [latency_min, latency_max] [s], dropped with probability
``loss``, and messages are delivered in the order they arrive, so with jitter a newer message
can overtake an older one. Link faults (:class:`cavplan.v2x.faults.LinkFaultSpec`) add loss,
delay or reordering from their start on.

:class:`cavplan.v2x.link.MecLink` is the interface the simulator uses: the MEC in this process
(:class:`cavplan.v2x.link.InProcessLink`) or as its own process over Zenoh; both send through a
:class:`SimulatedLink`."""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from cavplan.v2x.faults import LinkFaultSpec


class LinkParams(BaseModel):
    """Latency, jitter and loss of the MEC → vehicle link."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    latency_min: float = Field(0.010, ge=0, description="lowest one-way latency [s]")
    latency_max: float = Field(0.020, ge=0, description="highest one-way latency [s]")
    loss: float = Field(0.0, ge=0, lt=1, description="probability that a message is lost")

    @model_validator(mode="after")
    def _check(self) -> LinkParams:
        if self.latency_max < self.latency_min:
            raise ValueError("latency_max must not be below latency_min")
        return self


@dataclass
class SimulatedLink:
    """Delay line with uniform latency, jitter and loss of the MEC → vehicle radio link, and
    the link fault ``fault`` (:class:`cavplan.v2x.faults.LinkFaultSpec`). It carries anything
    with a ``seq`` (an :class:`ExternalMessage`, or sealed bytes)."""

    params: LinkParams
    rng: np.random.Generator
    fault: LinkFaultSpec = field(default_factory=LinkFaultSpec)
    _queue: list = field(default_factory=list)
    sent: int = 0
    lost: int = 0

    def send(self, message, t_send: float) -> None:
        self.sent += 1
        lost = self.rng.random() < self.fault.loss(self.params.loss, t_send)
        latency = self.rng.uniform(self.params.latency_min, self.params.latency_max)
        latency = self.fault.latency(self.rng, latency, t_send)
        if lost:
            self.lost += 1
            return
        self.inject(message, t_send + latency)

    def inject(self, message, t_arrival: float) -> None:
        """Put ``message`` on the air so that it arrives at t_arrival [s] (no loss draw): what
        an attacker within radio range does."""
        heapq.heappush(self._queue, (t_arrival, message.seq, self.sent, message))

    def deliver(self, t_now: float) -> list:
        out = []
        while self._queue and self._queue[0][0] <= t_now:
            out.append(heapq.heappop(self._queue)[-1])
        return out
