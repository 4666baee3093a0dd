"""One follower per robot: a lease in ``ALMemory`` kept alive by a heartbeat.

The key :data:`LEASE_KEY` holds ``[owner, host, pid, seq, wall_time, ttl_s]``; the holder
rewrites it every ``ttl_s / 6`` with ``seq + 1``. A lease is alive while its heartbeat is
younger than ``ttl_s``: read from the stamp when the holder runs on this host (same clock),
else by watching ``seq`` change for up to ``ttl_s`` (robots and workstations need not share a
clock). So a crashed follower's lease expires after ``ttl_s``. ALMemory has no compare-and-set:
after writing, the lease is read back, and the heartbeat checks the owner every beat, so of two
followers starting at the same instant at most one keeps going.
"""

from __future__ import annotations

import os
import socket
import time
import uuid
from dataclasses import dataclass
from typing import Any

from follower.errors import RobotBusyError
from follower.hw.naoqi.qicalls import timed

LEASE_KEY = "Follower/Lease"
RELEASED = ""  # what the key holds once its holder let go


@dataclass(frozen=True)
class LeaseValue:
    owner: str
    host: str
    pid: int
    seq: int
    wall: float
    ttl_s: float

    @classmethod
    def parse(cls, v: Any) -> LeaseValue | None:
        """The lease in ``v``, or None when the key is released or holds something else."""
        try:
            owner, host, pid, seq, wall, ttl = v
            return cls(str(owner), str(host), int(pid), int(seq), float(wall), float(ttl))
        except (TypeError, ValueError):
            return None

    def as_list(self) -> list[Any]:
        return [self.owner, self.host, self.pid, self.seq, self.wall, self.ttl_s]

    def describe(self) -> str:
        return f"pid {self.pid} on {self.host}"


def read_lease(memory: Any, timeout_s: float) -> LeaseValue | None:
    try:
        return LeaseValue.parse(timed(memory.getData, LEASE_KEY, timeout_s=timeout_s))
    except RuntimeError as e:
        if "timeout" in str(e).lower():
            raise
        return None  # no such key yet


class Lease:
    """This process's claim on one robot (``memory`` is its ALMemory proxy)."""

    def __init__(self, url: str, ttl_s: float = 3.0) -> None:
        self.url = url
        self.ttl_s = ttl_s
        self.host = socket.gethostname()
        self.owner = f"{self.host}/{os.getpid()}/{uuid.uuid4().hex[:8]}"
        self.seq = 0

    @property
    def period_s(self) -> float:
        return self.ttl_s / 6.0

    def _value(self) -> list[Any]:
        return LeaseValue(self.owner, self.host, os.getpid(), self.seq, time.time(), self.ttl_s).as_list()

    def alive(self, memory: Any, other: LeaseValue, timeout_s: float) -> bool:
        """Is ``other`` (someone else's lease) still kept alive by its holder?"""
        if other.host == self.host:  # same clock: the stamp says it
            return time.time() - other.wall < other.ttl_s
        deadline = time.monotonic() + other.ttl_s
        while time.monotonic() < deadline:
            time.sleep(min(0.25, other.ttl_s / 6.0))
            now = read_lease(memory, timeout_s)
            if now is None or now.owner != other.owner:
                return now is not None and now.owner != self.owner
            if now.seq != other.seq:
                return True
        return False

    def acquire(self, memory: Any, timeout_s: float = 2.0) -> None:
        """Take the lease or raise :class:`RobotBusyError` naming who holds it."""
        cur = read_lease(memory, timeout_s)
        if cur is not None and cur.owner != self.owner and self.alive(memory, cur, timeout_s):
            self._refuse(cur)
        timed(memory.insertData, LEASE_KEY, self._value(), timeout_s=timeout_s)
        time.sleep(0.05)  # let a write racing ours land, then see who won
        back = read_lease(memory, timeout_s)
        if back is not None and back.owner != self.owner:
            self._refuse(back)

    def beat(self, memory: Any, timeout_s: float) -> LeaseValue | None:
        """Renew; returns the other holder's lease if someone else holds it now (then no write)."""
        cur = read_lease(memory, timeout_s)
        if cur is not None and cur.owner != self.owner:
            return cur
        self.seq += 1
        timed(memory.insertData, LEASE_KEY, self._value(), timeout_s=timeout_s)
        return None

    def held_by_other(self, memory: Any, timeout_s: float) -> LeaseValue | None:
        cur = read_lease(memory, timeout_s)
        return cur if cur is not None and cur.owner != self.owner else None

    def release(self, memory: Any, timeout_s: float) -> None:
        """Let go, unless another follower holds the lease by now."""
        if self.held_by_other(memory, timeout_s) is None:
            timed(memory.insertData, LEASE_KEY, RELEASED, timeout_s=timeout_s)

    def _refuse(self, other: LeaseValue) -> None:
        raise RobotBusyError(
            f"the robot at {self.url} is already driven by another follower ({other.describe()}); "
            f"stop that one first (a crashed follower's claim expires {other.ttl_s:g} s after it stopped)"
        )
