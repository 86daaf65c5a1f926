"""Progress that shows wherever the output goes: a tqdm bar when stderr is a terminal, else one line
per stage with its time (a piped `make demo | tee log` used to print nothing for minutes, since
tqdm turns itself off without a terminal).

`progress(...)` takes tqdm's arguments that this project uses (an iterable or `total`, `initial`,
`desc`, `unit`) and returns an object with tqdm's `update`, `set_postfix_str`, `close`, `total`
and iteration. Without a terminal a line is printed when a stage ends: at each `set_postfix_str`
(the stage it names begins), at every tenth of `total`, and at `close`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable


class StageLines:
    """tqdm's interface, printing `desc: stage, done in 1.2 s (3/10 unit)` lines to `file`."""

    def __init__(self, iterable: Iterable | None = None, total: int | None = None, initial: int = 0, desc: str = "",
                 unit: str = "it", file=None) -> None:  # fmt: skip
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.total, self.n, self.desc, self.unit = total, initial, desc, unit
        self.file = file if file is not None else sys.stderr
        self._stage, self._t0, self._start = "", time.perf_counter(), time.perf_counter()
        self._next_tenth = self._tenth_after(initial)
        self._closed = False
        self._info = ""

    def _tenth_after(self, n: int) -> int | None:
        if not self.total:
            return None
        k = int(10 * n / self.total) + 1
        return -(-k * self.total // 10)  # ceil(k/10 · total)

    def _line(self, what: str) -> None:
        now = time.perf_counter()
        count = f"{self.n}/{self.total} {self.unit}" if self.total else f"{self.n} {self.unit}"
        info = f"; {self._info}" if self._info else ""
        print(f"{self.desc}: {what}, {now - self._t0:.1f} s ({count}, {now - self._start:.0f} s in all{info})",
              file=self.file, flush=True)  # fmt: skip
        self._t0 = now

    def set_postfix_str(self, s: str, refresh: bool = True) -> None:
        if s != self._stage:
            if self._stage:
                self._line(f"{self._stage} done")
            self._stage = s

    def set_postfix(self, **values) -> None:
        """Figures of the run so far (a loss, a return): shown in the next line, not a stage."""
        self._info = ", ".join(f"{k}={v}" for k, v in values.items())

    def update(self, n: int = 1) -> None:
        self.n += n
        if self._next_tenth is not None and self.n >= self._next_tenth and self.n < (self.total or 0):
            self._line(f"{self._stage or 'working'} ({100 * self.n // self.total}%)")
            self._next_tenth = self._tenth_after(self.n)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._line(f"{self._stage + ' done, ' if self._stage else ''}finished")

    def __iter__(self):
        for x in self.iterable:
            yield x
            self.update()
        self.close()

    def __enter__(self) -> StageLines:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


class _Silent(StageLines):
    def _line(self, what: str) -> None:
        pass


def progress(iterable: Iterable | None = None, *, total: int | None = None, initial: int = 0, desc: str = "",
             unit: str = "it", enabled: bool = True):  # fmt: skip
    """A tqdm bar on a terminal, StageLines elsewhere, nothing at all when not `enabled`."""
    if not enabled:
        return _Silent(iterable, total, initial, desc, unit)
    if sys.stderr.isatty():
        from tqdm import tqdm

        return tqdm(iterable, total=total, initial=initial, desc=desc, unit=unit)
    return StageLines(iterable, total, initial, desc, unit)
