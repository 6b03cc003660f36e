"""What the executor tells a policy while it serves: its telemetry, read by :func:`corridor_sdk.serve`.

The executor publishes one ``Telemetry`` record per chunk step on ``{prefix}/telemetry``: its
state, the chunk it runs (``chunk_seq``), and cumulative counters of faults (indexed as
``wire.FAULT_NAMES``) and of transitions into each state (``wire.EXECUTOR_STATE_NAMES``).
:class:`ExecutorFeedback` takes the records as they come and keeps

- the state: each change it sees is logged (WARNING into ``stopping`` or ``latched``, INFO
  otherwise); transitions are counted per state from the ``transitions_into`` counters;
- the faults per name, from the ``faults`` counters; the first increase of each name is logged
  at WARNING, later ones are only counted;
- the measured delay of each chunk sent: executor-clock time from the observation it answered
  to the first record whose ``chunk_seq`` is that chunk's seq. Records come once per chunk step,
  so this is an upper bound within one step (50 ms) of when the executor took the chunk up. A
  chunk refused, or superseded before a record showed it, has none; nor has one sent before a
  gap in the records' ``seq`` (the subscriber's queue of 4 dropped some, as it does when a
  lockstep executor runs ahead), or before the first record was read: the first record showing
  it may be among those missed. (The serve loop reads the records that came while ``act`` ran
  before it sends, so the gaps of a slow policy fall before its chunk.)

Counts are differences between the first record seen and the last, so a policy attached to a
running executor does not inherit earlier counts, and a record the subscriber's queue dropped
loses nothing. Counters that go backwards mean a new executor on the prefix: what was counted so
far is kept and counting goes on from its zero.
"""

from __future__ import annotations

import logging
from collections import deque
from typing import Any, Deque, Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import wire

log = logging.getLogger("corridor_sdk")

#: States whose entry is logged at WARNING: the arm is being stopped, or stays stopped.
WARN_STATES = ("stopping", "latched")

#: Chunks sent and not yet seen running that are remembered (for the measured delay).
AWAITED_KEPT = 64


def _names(names: Sequence[str], n: int, what: str) -> List[str]:
    # A counter past the names this build knows (a newer executor's class) keeps its index.
    return [names[i] if i < len(names) else f"{what}{i}" for i in range(n)]


class ExecutorFeedback:
    """Counts and logs what the executor's telemetry records say (module docstring)."""

    def __init__(self, state_names: Sequence[str] = wire.EXECUTOR_STATE_NAMES, fault_names: Sequence[str] = wire.FAULT_NAMES):
        self.state_names = list(state_names)
        self.fault_names = _names(fault_names, wire.FAULT_COUNTERS, "fault")
        self.trans_names = _names(state_names, len(wire.Telemetry().transitions_into), "state")
        self.records = 0
        self.state: Optional[int] = None
        self.delays_ns: List[int] = []
        self.delay_steps_max = 0  # the executor's own estimate (Observation.delay_steps), largest and last
        self.delay_steps_last = 0
        self.last_sent_seq: Optional[int] = None
        self._last_record_seq: Optional[int] = None
        self._first: Optional[Tuple[np.ndarray, np.ndarray]] = None
        self._last: Optional[Tuple[np.ndarray, np.ndarray]] = None
        self._carried = (np.zeros(len(self.fault_names), np.int64), np.zeros(len(self.trans_names), np.int64))
        self._warned: set = set()
        # [chunk seq, its observation's time_ns, no record dropped since it was sent]
        self._awaited: Deque[List[Any]] = deque(maxlen=AWAITED_KEPT)

    def state_name(self, s: int) -> str:
        return self.state_names[s] if 0 <= s < len(self.state_names) else f"state{s}"

    def sent(self, seq: int, obs_time_ns: int) -> None:
        """Chunk ``seq``, answering the observation stamped ``obs_time_ns``, went out."""
        # Sent before any record was read: whether records were missed before it is unknown.
        self._awaited.append([int(seq), int(obs_time_ns), self._last_record_seq is not None])
        self.last_sent_seq = int(seq)

    def observation(self, o: wire.Observation) -> None:
        """Note the executor's delay estimate an observation carries (chunk steps)."""
        self.delay_steps_last = int(o.delay_steps)
        self.delay_steps_max = max(self.delay_steps_max, self.delay_steps_last)

    def record(self, t: wire.Telemetry) -> None:
        """Take one telemetry record."""
        self.records += 1
        if self._last_record_seq is not None and int(t.seq) != self._last_record_seq + 1:
            for a in self._awaited:
                a[2] = False
        self._last_record_seq = int(t.seq)
        faults = np.ctypeslib.as_array(t.faults).astype(np.int64)
        trans = np.ctypeslib.as_array(t.transitions_into).astype(np.int64)
        if self._last is not None and ((faults < self._last[0]).any() or (trans < self._last[1]).any()):
            log.warning("executor telemetry counters went backwards: a new executor on this prefix; counting on from its zero")
            self._carried = (self._carried[0] + self._last[0] - self._first[0], self._carried[1] + self._last[1] - self._first[1])
            self._first = self._last = (np.zeros_like(faults), np.zeros_like(trans))
        if self._first is None:
            self._first = self._last = (faults, trans)
        before = self.faults()
        self._last = (faults, trans)
        self._log_faults(before, int(t.chunk_seq))
        s = int(t.state)
        if self.state is None:
            log.info("executor state: %s (first telemetry record)", self.state_name(s))
        elif s != self.state:
            new = self.state_name(s)
            log.log(logging.WARNING if new in WARN_STATES else logging.INFO, "executor state %s -> %s", self.state_name(self.state), new)
        self.state = s
        self._match_chunk(int(t.chunk_seq), int(t.time_ns))

    def _log_faults(self, before: Dict[str, int], running: int) -> None:
        for name, n in self.faults().items():
            up = n - before.get(name, 0)
            if up > 0 and name not in self._warned:
                self._warned.add(name)
                what = "executor refused chunks" if self.fault_names.index(name) < wire.CHUNK_ERROR_CLASSES else "executor fault"
                sent = f"seq {self.last_sent_seq}" if self.last_sent_seq is not None else "none"
                runs = f"runs seq {running}" if running else "runs no chunk"
                log.warning("%s: %s +%d (last chunk sent: %s; the executor %s); further increases are only counted",
                            what, name, up, sent, runs)

    def _match_chunk(self, chunk_seq: int, time_ns: int) -> None:
        if not chunk_seq:
            return
        for i, (seq, obs_ns, exact) in enumerate(self._awaited):
            if seq == chunk_seq:
                if exact and time_ns >= obs_ns:
                    self.delays_ns.append(time_ns - obs_ns)
                # Sequences only grow: an older chunk not seen by now was refused or superseded.
                for _ in range(i + 1):
                    self._awaited.popleft()
                return

    def _diff(self, j: int) -> np.ndarray:
        if self._first is None:
            return self._carried[j]
        return self._carried[j] + self._last[j] - self._first[j]

    def faults(self) -> Dict[str, int]:
        """Faults counted while serving, by name (only those that occurred)."""
        return {n: int(v) for n, v in zip(self.fault_names, self._diff(0)) if v > 0}

    def transitions(self) -> Dict[str, int]:
        """Transitions into each state while serving, by state name (only those that occurred)."""
        return {n: int(v) for n, v in zip(self.trans_names, self._diff(1)) if v > 0}

    def delay_ms(self) -> Tuple[Optional[float], Optional[float]]:
        """p50 and max of the measured delays (ms), or (None, None) without any."""
        if not self.delays_ns:
            return None, None
        d = np.asarray(self.delays_ns, np.float64) / 1e6
        return round(float(np.median(d)), 3), round(float(d.max()), 3)


def fault_note(faults: Dict[str, int]) -> str:
    """``"plan_mismatch 3, obs_too_old 1"``, the largest first; empty without faults."""
    return ", ".join(f"{n} {c}" for n, c in sorted(faults.items(), key=lambda kv: (-kv[1], kv[0])))
