"""Frame accounting shared by the nodes: sent, received, rejected by reason, lost."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field


@dataclass
class FrameStats:
    sent: int = 0
    received: int = 0
    lost: int = 0
    late: int = 0
    send_errors: int = 0
    timeouts: int = 0          # lockstep cycles that went without an answer
    diagnostic: int = 0        # frames handed to the UDS stack (ISO-TP counts its own errors)
    rejected_by_reason: Counter = field(default_factory=Counter)

    def reject(self, reason: str) -> None:
        self.rejected_by_reason[reason] += 1

    @property
    def rejected(self) -> int:
        return sum(self.rejected_by_reason.values())

    def as_dict(self) -> dict:
        return {"sent": self.sent, "received": self.received, "rejected": self.rejected,
                "lost": self.lost, "late": self.late, "send_errors": self.send_errors, "timeouts": self.timeouts,
                "diagnostic": self.diagnostic,
                "rejected_by_reason": dict(sorted(self.rejected_by_reason.items()))}

