"""Describe the machine a benchmark ran on: cores, CPU model, memory, load, library versions."""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path
from typing import Any

import psutil


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The first `model name` line of /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        for line in cpuinfo.read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


_DISTRIBUTIONS = {"nuscenes": "nuscenes-devkit"}


def _version(module: str) -> str | None:
    try:
        mod = __import__(module)
    except ImportError:
        return None
    version = getattr(mod, "__version__", None)
    if version is None:
        from importlib import metadata

        try:
            version = metadata.version(_DISTRIBUTIONS.get(module, module))
        except metadata.PackageNotFoundError:
            version = "?"
    return str(version)


def other_processes(min_cpu_percent: float = 5.0) -> list[dict[str, Any]]:
    """Processes outside this process tree that used noticeable CPU over a short window."""
    mine = {psutil.Process().pid, *(p.pid for p in psutil.Process().children(recursive=True))}
    procs = [p for p in psutil.process_iter(["name"]) if p.pid not in mine]
    for p in procs:
        try:
            p.cpu_percent(None)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    psutil.cpu_percent(0.5)
    busy = []
    for p in procs:
        try:
            pct = p.cpu_percent(None)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        if pct >= min_cpu_percent:
            busy.append({"pid": p.pid, "name": p.info.get("name"), "cpu_percent": round(pct, 1)})
    return sorted(busy, key=lambda d: -d["cpu_percent"])


def describe() -> dict[str, Any]:
    """A JSON-able description of this machine and its current load."""
    vm = psutil.virtual_memory()
    return {
        "cpu_model": cpu_model(),
        "logical_cores": os.cpu_count(),
        "physical_cores": psutil.cpu_count(logical=False),
        "usable_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "memory_gib": round(vm.total / 2**30, 1),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "versions": {m: _version(m) for m in ("numpy", "pyarrow", "cv2", "dask", "distributed", "torch",
                                              "nuscenes", "webdataset")},
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE"),
    }


def busy_cpu_s() -> float:
    """CPU seconds the whole machine has been busy (all cores, every process) since boot."""
    t = psutil.cpu_times()
    return float(sum(getattr(t, f, 0.0) for f in ("user", "nice", "system", "irq", "softirq", "steal")))


def own_cpu_s() -> float:
    """CPU seconds of this process plus its waited-for descendants (resource.getrusage)."""
    import resource

    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        ru = resource.getrusage(who)
        total += ru.ru_utime + ru.ru_stime
    return total


def sharing(busy0: float, own0: float, wall_s: float) -> dict[str, Any]:
    """How much CPU other processes used while the benchmark ran (from `busy_cpu_s`/`own_cpu_s` at start)."""
    other = max(0.0, (busy_cpu_s() - busy0) - (own_cpu_s() - own0))
    cores = os.cpu_count() or 1
    return {"other_cpu_s": round(other, 1), "own_cpu_s": round(own_cpu_s() - own0, 1),
            "other_share_of_machine": round(other / (wall_s * cores), 3) if wall_s else None}
