"""Measurement primitives: repeated timings with medians, process-tree CPU / I/O counters, RSS sampling.

CPU and I/O are read from psutil for this process plus every descendant (dask nannies and workers,
DataLoader workers), so a figure covers all the processes that did the work. I/O is reported both at
the syscall level (`read_chars` / `write_chars`: bytes passed to read()/write(), page cache included,
memory-mapped reads excluded) and at the storage level (`read_bytes` / `write_bytes`).
"""

from __future__ import annotations

import dataclasses
import logging
import statistics
import threading
import time
from typing import Any, Callable, Iterable, Sequence

import psutil

log = logging.getLogger(__name__)

IO_FIELDS = ("read_chars", "write_chars", "read_bytes", "write_bytes")


def median(values: Sequence[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def ratio(a: float, b: float) -> float | None:
    """a / b rounded, None when b is 0 or missing."""
    if not b or a is None or b != b:
        return None
    return round(a / b, 3)


@dataclasses.dataclass(frozen=True)
class TreeCounters:
    """CPU seconds (user + system) and I/O bytes summed over a process and its live descendants."""

    cpu_s: float
    io: dict[str, int]
    pids: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _procs(root: psutil.Process) -> list[psutil.Process]:
    try:
        return [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return [root]


def tree_counters(pid: int | None = None) -> TreeCounters:
    root = psutil.Process(pid)
    cpu, io, pids = 0.0, dict.fromkeys(IO_FIELDS, 0), []
    for p in _procs(root):
        try:
            t = p.cpu_times()
            c = p.io_counters()
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        cpu += t.user + t.system
        for f in IO_FIELDS:
            io[f] += int(getattr(c, f, 0))
        pids.append(p.pid)
    return TreeCounters(cpu, io, tuple(pids))


def counters_delta(before: TreeCounters, after: TreeCounters) -> dict[str, Any]:
    """after - before. Processes that appeared in between count from zero (their whole life)."""
    return {"cpu_s": round(after.cpu_s - before.cpu_s, 4),
            "io": {f: after.io[f] - before.io[f] for f in IO_FIELDS}}


class RssSampler:
    """Samples the RSS of selected processes every `interval` s in a thread.

    `select(root) -> list[Process]` picks the processes (default: every descendant of this process);
    `series` holds (t, pid, rss bytes) tuples. Use as a context manager.
    """

    def __init__(self, select: Callable[[psutil.Process], Iterable[psutil.Process]] | None = None,
                 interval: float = 0.05) -> None:
        self.root = psutil.Process()
        self.select = select or (lambda r: r.children(recursive=True))
        self.interval = interval
        self.series: list[tuple[float, int, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="rss-sampler", daemon=True)
        self._t0 = 0.0

    def __enter__(self) -> "RssSampler":
        self._t0 = time.perf_counter()
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join()

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.interval)

    def sample(self) -> None:
        now = time.perf_counter() - self._t0
        try:
            procs = list(self.select(self.root))
        except psutil.NoSuchProcess:
            return
        for p in procs:
            try:
                self.series.append((now, p.pid, p.memory_info().rss))
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue

    def per_process(self) -> dict[int, list[tuple[float, int]]]:
        out: dict[int, list[tuple[float, int]]] = {}
        for t, pid, rss in self.series:
            out.setdefault(pid, []).append((t, rss))
        return out

    def summary(self) -> dict[str, Any]:
        """Peak RSS over the sampled processes and, per process, the growth from the first to the last
        quarter of its samples (max of each quarter), in MiB."""
        per = self.per_process()
        procs = {str(pid): rss_profile([r for _, r in s]) for pid, s in per.items() if s}
        peak = max((p["peak_mib"] for p in procs.values()), default=0.0)
        growth = max((p["growth_mib"] for p in procs.values()), default=0.0)
        return {"processes": len(procs), "samples": len(self.series), "peak_mib": peak,
                "max_growth_mib": growth, "per_process": procs}


def rss_profile(values: Sequence[int]) -> dict[str, float]:
    """Peak and first-quarter vs last-quarter maxima (MiB) of an RSS series."""
    mib = [v / 2**20 for v in values]
    q = max(1, len(mib) // 4)
    first, last = max(mib[:q]), max(mib[-q:])
    return {"samples": len(mib), "peak_mib": round(max(mib), 1), "first_quarter_mib": round(first, 1),
            "last_quarter_mib": round(last, 1), "growth_mib": round(last - first, 1)}


def timed(fn: Callable[[], Any]) -> tuple[float, float, Any]:
    """(wall s, this-process cpu s, result) of one call."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def repeat(fn: Callable[[], dict[str, Any]], n: int, label: str) -> list[dict[str, Any]]:
    """Call `fn` n times (each returns a dict of figures); log each run."""
    runs = []
    for i in range(n):
        r = fn()
        log.info("%s run %d/%d: %s", label, i + 1, n,
                 {k: v for k, v in r.items() if isinstance(v, (int, float))})
        runs.append(r)
    return runs


def medians(runs: Sequence[dict[str, Any]], keys: Iterable[str]) -> dict[str, float]:
    """Median over runs of each numeric key (runs missing a key are ignored for it)."""
    out = {}
    for k in keys:
        vals = [r[k] for r in runs if isinstance(r.get(k), (int, float))]
        if vals:
            out[k] = round(median(vals), 4)
    return out
