"""Progress bars over dask futures: tasks done / total and units (samples) per second."""

from __future__ import annotations

import sys
import time
from typing import Any, Iterator


def track(client: Any, futures: list[Any], label: str, *, total_units: int = 0,
          enabled: bool = True) -> Iterator[dict[str, Any]]:
    """Yield each future's result as it completes, updating a tqdm bar on stderr."""
    from distributed import as_completed
    from tqdm import tqdm

    bar = tqdm(total=len(futures), desc=f"{label:>8}", unit="task", file=sys.stderr,
               disable=not enabled, leave=True, dynamic_ncols=True)
    t0 = time.perf_counter()
    units = 0
    try:
        for fut in as_completed(futures):
            result = fut.result()
            units += int(result.get("units", 0) or 0)
            rate = units / max(time.perf_counter() - t0, 1e-9)
            bar.set_postfix_str(f"{units}/{total_units} samples, {rate:.1f}/s", refresh=False)
            bar.update(1)
            yield result
    finally:
        bar.close()
