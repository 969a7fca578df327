"""Time of ``read_run`` per file with the compiled step decoder and with the protobuf class.

Both paths read the same files side by side in one process, alternating, after a warm-up
(numba's compile or cache load, the OS page cache); medians over the repeats. The
protobuf path is ``pipeline.log_reader._decode_steps_protobuf`` put in place of the
dispatcher for its turn, which is what every read did before the compiled path existed.

    python bench/read_speed.py "/tmp/sw1/planner.l=1,planner.m=3" [--repeats 5]
"""
from __future__ import annotations

import argparse
import statistics
import time

from pipeline import log_reader
from pipeline.log_format import iter_run_files
from pipeline.log_salvage import scan_file


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell", help="a cell directory of run_*.mcap files")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    files = list(iter_run_files(args.cell))
    dispatch = log_reader._decode_steps
    paths = {"compiled": dispatch, "protobuf": log_reader._decode_steps_protobuf}
    ms: dict[str, list[float]] = {name: [] for name in [*paths, "scan_file only"]}
    try:
        for repeat in range(args.repeats + 1):
            for name, decode in paths.items():
                log_reader._decode_steps = decode
                start = time.perf_counter()
                for path in files:
                    log_reader.read_run(path)
                if repeat:  # the first round warms up
                    ms[name].append((time.perf_counter() - start) / len(files) * 1e3)
            start = time.perf_counter()
            for path in files:
                scan_file(path.read_bytes())
            if repeat:
                ms["scan_file only"].append((time.perf_counter() - start) / len(files) * 1e3)
    finally:
        log_reader._decode_steps = dispatch
    print(f"{len(files)} files, {args.repeats} repeats: ms per file, median (min-max)")
    for name, values in ms.items():
        print(f"  {name:<15} {statistics.median(values):6.2f}  "
              f"({min(values):.2f}-{max(values):.2f})")


if __name__ == "__main__":
    main()
