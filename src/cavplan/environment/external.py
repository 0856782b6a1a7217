"""The external environment model L_ext as the vehicle receives it: an object list with its
time stamp and sequence number (:class:`ExternalMessage`), and the vehicle's receiver, which
keeps the newest message by time stamp and discards older ones that arrive late (counted in
``out_of_order``). The planner compensates the remaining age by prediction
(:func:`cavplan.environment.relevance.extract_relevant_objects`)."""

from __future__ import annotations

from dataclasses import dataclass

from cavplan.environment.objects import ObjectState


@dataclass(frozen=True)
class ExternalMessage:
    """L_ext as published: object list valid at ``stamp`` [s], sequence number ``seq``."""

    stamp: float
    seq: int
    objects: tuple[ObjectState, ...]


@dataclass
class ExternalReceiver:
    """Vehicle side: the newest L_ext by time stamp; late older messages are discarded."""

    latest: ExternalMessage | None = None
    received: int = 0
    out_of_order: int = 0

    def accept(self, messages: list[ExternalMessage]) -> None:
        for m in messages:
            self.received += 1
            if self.latest is not None and m.stamp <= self.latest.stamp:
                self.out_of_order += 1
                continue
            self.latest = m
