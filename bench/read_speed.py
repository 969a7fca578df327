"""Time of ``read_run`` per file: the compiled record scan against the Python scan, and the
compiled step decoder against the protobuf class.

Every path reads the same files side by side in one process, in turn, after a warm-up
(numba's compile or cache load, the OS page cache); medians over the repeats, with the
lowest and highest. The paths:

- ``read``: ``read_run`` as it is (compiled record scan, compiled step decoder);
- ``read, python scan``: ``read_run`` with the chunks' records scanned in Python
  (``scan_file(..., compiled=False)``, what every read did before the compiled scan);
- ``read, protobuf`` (with ``--protobuf``): the Python scan and the protobuf class
  (``pipeline.log_reader._decode_steps_protobuf``), what reads did before either;
- ``scan`` and ``python scan``: ``scan_file`` alone, compiled and in Python.

    python bench/read_speed.py "/tmp/sw1/planner.l=1,planner.m=3" [--repeats 5] [--protobuf]
"""
from __future__ import annotations

import argparse
import functools
import os
import statistics
import time

from pipeline import log_reader
from pipeline.log_format import iter_run_files
from pipeline.log_salvage import scan_file


def measure(cell, repeats: int = 5, protobuf: bool = False) -> dict:
    """ms per file of each path (module docstring) over the run files of ``cell``:
    ``{"files", "repeats", "load_average", "ms_per_file": {path: {"median", "min", "max"}},
    "speedup": python scan / compiled scan, for the read and the scan alone}``."""
    files = list(iter_run_files(cell))
    decode, scan = log_reader._decode_steps, log_reader.scan_file
    python_scan = functools.partial(scan_file, compiled=False)
    reads = {"read": (decode, scan), "read, python scan": (decode, python_scan)}
    if protobuf:
        reads["read, protobuf"] = (log_reader._decode_steps_protobuf, python_scan)
    ms: dict[str, list[float]] = {name: [] for name in [*reads, "scan", "python scan"]}
    load = os.getloadavg()
    try:
        for repeat in range(repeats + 1):
            for name, (dec, sc) in reads.items():
                log_reader._decode_steps, log_reader.scan_file = dec, sc
                start = time.perf_counter()
                for path in files:
                    log_reader.read_run(path)
                if repeat:  # the first round warms up
                    ms[name].append((time.perf_counter() - start) / len(files) * 1e3)
            for name, compiled in (("scan", True), ("python scan", False)):
                start = time.perf_counter()
                for path in files:
                    scan_file(path.read_bytes(), compiled=compiled)
                if repeat:
                    ms[name].append((time.perf_counter() - start) / len(files) * 1e3)
    finally:
        log_reader._decode_steps, log_reader.scan_file = decode, scan
    stats = {name: {"median": statistics.median(v), "min": min(v), "max": max(v)}
             for name, v in ms.items()}
    return {"files": len(files), "repeats": repeats,
            "load_average": [*load, *os.getloadavg()],
            "ms_per_file": stats,
            "speedup": {"read": stats["read, python scan"]["median"] / stats["read"]["median"],
                        "scan": stats["python scan"]["median"] / stats["scan"]["median"]}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell", help="a cell directory of run_*.mcap files")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--protobuf", action="store_true",
                        help="also time the protobuf class with the Python scan")
    args = parser.parse_args()
    result = measure(args.cell, args.repeats, args.protobuf)
    print(f"{result['files']} files, {args.repeats} repeats, load average before "
          f"{result['load_average'][0]:.2f}, after {result['load_average'][3]:.2f}: "
          "ms per file, median (min-max)")
    for name, v in result["ms_per_file"].items():
        print(f"  {name:<18} {v['median']:6.2f}  ({v['min']:.2f}-{v['max']:.2f})")
    print(f"  python scan / compiled scan: read x{result['speedup']['read']:.2f}, "
          f"scan alone x{result['speedup']['scan']:.2f}")


if __name__ == "__main__":
    main()
