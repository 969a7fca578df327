"""Runs done / total with an ETA while ``aoa-run`` works: :class:`Progress`. Nothing here
changes a result."""
from __future__ import annotations

import sys
import time


def _hms(seconds: float) -> str:
    s = int(max(seconds, 0) + 0.5)
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """Runs done / total with an ETA, per cell and across a sweep.

    ``mode``: ``bar`` (tqdm bars on stderr), ``log`` (a plain line on stderr every
    ``log_every_s`` seconds and at the end of each cell), ``none``, or ``auto`` (``bar``
    when stderr is a TTY, else ``log``).
    """

    def __init__(self, mode: str = "auto", log_every_s: float = 10.0, *,
                 sweep_runs: int | None = None, sweep_cells: int | None = None, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        if mode == "auto":
            isatty = getattr(self.stream, "isatty", None)
            mode = "bar" if isatty is not None and isatty() else "log"
        if mode not in ("bar", "log", "none"):
            raise ValueError(f"runner.progress: must be auto, bar, log or none, got {mode!r}")
        self.mode = mode
        self.log_every_s = float(log_every_s)
        self.sweep_runs = sweep_runs
        self.sweep_cells = sweep_cells
        self.sweep_done = 0          # runs done (kept or computed or failed) across the sweep
        self.cell_index = 0
        self._computed = 0           # runs computed in this process, for the sweep rate
        self._t0 = time.monotonic()
        self._sweep_bar = None
        self._bar = None

    def start_cell(self, label: str, total: int, done: int) -> None:
        self.cell_index += 1
        self.label, self.total, self.done, self.failed = label, int(total), int(done), 0
        self.cell_t0 = self._last_log = time.monotonic()
        self.cell_computed = 0
        self.sweep_done += done
        if self.mode == "bar":
            from tqdm import tqdm

            multi = self.sweep_runs is not None and (self.sweep_cells or 0) > 1
            if multi and self._sweep_bar is None:
                self._sweep_bar = tqdm(total=self.sweep_runs, initial=0, desc="sweep", unit="run",
                                       file=self.stream, position=0, dynamic_ncols=True)
            if self._sweep_bar is not None:
                self._sweep_bar.update(done)
            desc = self._cell_desc()
            desc = desc if len(desc) <= 60 else desc[:59] + "…"
            self._bar = tqdm(total=self.total, initial=done, desc=desc, unit="run",
                             file=self.stream, position=1 if multi else 0, leave=False,
                             dynamic_ncols=True)

    def _cell_desc(self) -> str:
        n = f"cell {self.cell_index}/{self.sweep_cells}" if self.sweep_cells else "cell"
        return f"{n} {self.label}" if self.label else n

    def advance(self, ok: int, failed: int) -> None:
        n = ok + failed
        self.done += n
        self.failed += failed
        self.cell_computed += n
        self._computed += n
        self.sweep_done += n
        if self.mode == "bar":
            self._bar.update(n)
            if failed:
                self._bar.set_postfix(failed=self.failed)
            if self._sweep_bar is not None:
                self._sweep_bar.update(n)
        elif self.mode == "log" and time.monotonic() - self._last_log >= self.log_every_s:
            self._log_line()

    def _log_line(self) -> None:
        now = time.monotonic()
        self._last_log = now
        el = now - self.cell_t0
        rate = self.cell_computed / el if el > 0 else 0.0
        left = self.total - self.done
        eta = _hms(left / rate) if rate > 0 else "?"
        msg = (f"aoa-run: {self._cell_desc()}: {self.done}/{self.total} runs"
               f" ({self.failed} failed), elapsed {_hms(el)}, ETA {eta}")
        if self.sweep_runs is not None and (self.sweep_cells or 0) > 1:
            sel = now - self._t0
            srate = self._computed / sel if sel > 0 else 0.0
            sleft = self.sweep_runs - self.sweep_done
            seta = _hms(sleft / srate) if srate > 0 else "?"
            msg += f" | sweep {self.sweep_done}/{self.sweep_runs} runs, ETA {seta}"
        print(msg, file=self.stream, flush=True)

    def write(self, message: str, file=None) -> None:
        """Print a line without tearing the bars (tqdm.write clears and redraws them)."""
        file = file if file is not None else sys.stdout
        if self.mode == "bar":
            from tqdm import tqdm

            tqdm.write(message, file=file)
            file.flush()
        else:
            print(message, file=file, flush=True)

    def end_cell(self) -> None:
        if self.mode == "bar" and self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.mode == "log":
            self._log_line()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self._sweep_bar is not None:
            self._sweep_bar.close()
            self._sweep_bar = None
