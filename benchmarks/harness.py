"""Small timing harness shared by the benchmarks: best-of-N wall time, peak memory, a result table.

Each ``benchmarks/bench_<topic>.py`` defines ``main(results: Results) -> None`` and records rows with
``results.add(...)``; ratios are against a baseline measured in the same run.
"""

from __future__ import annotations

import gc
import resource
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, field


def best_time(fn: Callable[[], object], repeat: int = 7, number: int = 1) -> float:
    """Best wall time (s) of ``number`` calls of ``fn``, over ``repeat`` rounds (after one warm-up)."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def peak_traced_mib(fn: Callable[[], object]) -> float:
    """Peak Python/NumPy heap allocation (MiB) during one call of ``fn`` (tracemalloc)."""
    gc.collect()
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 2**20


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@dataclass
class Row:
    """One benchmark result."""

    name: str
    seconds: float
    target: float | None = None
    baseline: str | None = None
    baseline_seconds: float | None = None
    memory_mib: float | None = None
    note: str = ""

    def line(self) -> str:
        parts = [f"{self.name:<52s} {self.seconds * 1e3:10.3f} ms"]
        if self.target is not None:
            ok = "ok" if self.seconds <= self.target else "OVER"
            parts.append(f"target {self.target * 1e3:.0f} ms [{ok}]")
        if self.baseline_seconds:
            parts.append(f"{self.seconds / self.baseline_seconds:.2f}x {self.baseline} "
                         f"({self.baseline_seconds * 1e3:.3f} ms)")
        if self.memory_mib is not None:
            parts.append(f"peak {self.memory_mib:.1f} MiB")
        if self.note:
            parts.append(self.note)
        return "  ".join(parts)


@dataclass
class Results:
    """Collects rows and prints each as it arrives."""

    rows: list[Row] = field(default_factory=list)

    def add(self, name: str, seconds: float, **kw) -> Row:
        row = Row(name, seconds, **kw)
        self.rows.append(row)
        print(row.line(), flush=True)
        return row
