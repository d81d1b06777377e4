"""The result of one run (the master's, the in-process runner's, another tool's).

Its own module, free of fmpy: reading, reporting and plotting a result on disk
(``spacerobot report``, ``plot``, ``animate``) loads no FMI machinery.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Result:
    """Recorded signals (columns 'fmu.var'), status and metadata of one run."""

    time: np.ndarray
    data: dict
    units: dict
    complete: bool
    error: str | None = None
    diverged: dict | None = None
    wall_time: float = 0.0
    meta: dict = field(default_factory=dict)
    stop_reason: str | None = None     # 'interrupted' | 'timeout': stopped from outside
    # seconds of the stepping loop alone (after initialisation, until the last step):
    # 'stepping' wall, 'stepping_cpu' CPU of the calling thread (the FMUs run in it)
    timing: dict = field(default_factory=dict)

    def __getitem__(self, key):
        return self.data[key]

    @property
    def status(self) -> str:
        """ok | diverged | failed | interrupted | timeout (one word for tables and JSON)."""
        if self.complete:
            return "ok"
        if self.stop_reason:
            return self.stop_reason
        return "diverged" if self.diverged else "failed"

