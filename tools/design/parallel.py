"""The tolerance sweeps' map over samples: serial, on every core (joblib), or on a Dask
cluster (``hilrt[dask]``), with the results in the samples' order whatever ran them.

Every sample is drawn (seeded) before the map starts and each result depends on its sample
alone, so a parallel or a cluster run gives exactly the serial run's figures. Progress goes
to stdout with the report: on a terminal one line rewritten in place, otherwise a plain line
every PROGRESS_EVERY of the samples, each with the time elapsed and an estimate of the time
left (elapsed / done x remaining).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from hilrt.rt.errors import InputError

PROGRESS_EVERY = 0.1
"""Fraction of the samples between two plain progress lines."""
DASK_CONNECT_S = 10.0
"""How long to wait for the Dask scheduler before giving up."""


@dataclass(frozen=True)
class Runner:
    """How a sweep runs: ``jobs`` worker processes (None: every core, 1: in this process),
    or on the Dask scheduler at ``dask_address`` (tcp://HOST:PORT); ``progress`` lines."""

    jobs: int | None = 1
    dask_address: str | None = None
    progress: bool = False

    def map(
        self, fn: Callable[[Any], Any], items: Sequence[Any], label: str, unit: str = "samples"
    ) -> list[Any]:
        """[fn(x) for x in items], run as this Runner says; progress lines count ``unit``."""
        report = _Progress(label, len(items), unit) if self.progress else None
        if self.dask_address:
            return self._on_dask(fn, items, report)
        if self.jobs == 1 or len(items) < 2:
            return _collect((fn(x) for x in items), report)
        import joblib

        par = joblib.Parallel(n_jobs=-1 if self.jobs is None else self.jobs, return_as="generator")
        return _collect(par(joblib.delayed(fn)(x) for x in items), report)

    def _on_dask(self, fn, items, report) -> list[Any]:
        try:
            import joblib
            from dask.distributed import Client
        except ImportError:
            raise InputError(
                None, "--dask", "needs the optional extra dask: pip install 'hilrt[dask]'"
            ) from None
        try:
            client = Client(self.dask_address, timeout=DASK_CONNECT_S)
        except OSError as exc:
            raise InputError(
                None, "--dask", f"no Dask scheduler at {self.dask_address} ({exc})"
            ) from None
        with client, joblib.parallel_config(backend="dask"):
            par = joblib.Parallel(return_as="generator")
            return _collect(par(joblib.delayed(fn)(x) for x in items), report)


def check_jobs(jobs: int | None) -> int | None:
    """--jobs: a positive integer or None (every core)."""
    if jobs is not None and jobs < 1:
        raise InputError(None, "--jobs", f"must be a positive integer, got {jobs}")
    return jobs


def _collect(results, report: _Progress | None) -> list[Any]:
    out = []
    for r in results:
        out.append(r)
        if report is not None:
            report.step(len(out))
    return out


class _Progress:
    def __init__(self, label: str, total: int, unit: str):
        self.label, self.total, self.unit = label, total, unit
        self.t0 = time.monotonic()
        self.tty = sys.stdout.isatty()
        self.next_line = max(1, round(PROGRESS_EVERY * total))

    def step(self, done: int) -> None:
        if not self.tty and done < self.next_line and done < self.total:
            return
        self.next_line += max(1, round(PROGRESS_EVERY * self.total))
        elapsed = time.monotonic() - self.t0
        left = elapsed / done * (self.total - done)
        text = (
            f"{self.label}: {done}/{self.total} {self.unit}, {elapsed:.0f} s elapsed, "
            f"about {left:.0f} s left"
        )
        end = "\n" if not self.tty or done == self.total else ""
        print(("\r" if self.tty else "") + text, end=end, flush=True)
