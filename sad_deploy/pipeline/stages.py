"""Stage bookkeeping of a compile: the observer protocol (the CLI's progress) and the log of
stage records and wall times."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from typing import Protocol

from sad_deploy.report.model import StageRecord, Status

Advance = Callable[[int, int], None]
"""Progress inside a stage: (done, total) units of work, e.g. graph nodes run."""


class Observer(Protocol):
    """Receives stage starts (the CLI shows them as rich progress)."""

    def stage(self, name: str, description: str) -> AbstractContextManager[Advance | None]:
        """A context that spans the stage; its value, if any, is told the stage's progress."""
        ...


class Silent:
    def stage(self, name: str, description: str) -> AbstractContextManager[Advance | None]:
        return nullcontext()


def _ignore(done: int, total: int) -> None:
    return None


@dataclass
class StageLog:
    """Stage records and wall times of one compile (internal, mutable while it runs)."""

    observer: Observer
    stages: list[StageRecord] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def stage(self, name: str, description: str) -> Iterator[Advance]:
        start = time.perf_counter()
        with self.observer.stage(name, description) as advance:
            yield advance or _ignore
        self.timings[name] = round(time.perf_counter() - start, 3)

    def record(self, name: str, status: Status, detail: str) -> None:
        self.stages.append(StageRecord(name=name, status=status, detail=detail))


__all__ = ["Advance", "Observer", "Silent", "StageLog"]
