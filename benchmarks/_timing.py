"""Timing helpers shared by the benchmark scripts: one core, warm-up, median and p99."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


def pin_one_core() -> None:
    """Restrict this process (and BLAS/torch threads) to one core, where the OS allows."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):  # not permitted in some containers
            os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def time_calls(fn: Callable[[], Any], *, repeats: int, warmup: int = 10) -> dict[str, float]:
    """Time ``fn`` ``repeats`` times after ``warmup`` calls; return median/p99/mean [ms]."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples[i] = time.perf_counter() - t0
    ms = samples * 1e3
    return {
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "n": repeats,
    }


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cores_used": 1,
        "cpu_count": os.cpu_count(),
    }


def print_report(title: str, result: dict[str, Any], rows: Sequence[Sequence[object]]) -> None:
    """Print the JSON result, then a plain table of ``rows`` (first row = header)."""
    print(json.dumps(result, indent=2))
    print_table(title, rows)


def print_table(title: str, rows: Sequence[Sequence[object]]) -> None:
    """Print a plain table of ``rows`` (first row = header) under ``title``."""
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    print(f"\n{title}")
    for k, row in enumerate(rows):
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)))
        if k == 0:
            print("  ".join("-" * w for w in widths))
