"""Progress of long phases: a tqdm bar on a terminal, log lines elsewhere.

Without a terminal (CI logs, Slurm, ``nohup``) a bar would print nothing useful, so
:func:`progress` returns a :class:`LogProgress` instead: one line when the phase starts, a
line every :data:`LOG_EVERY_S` seconds with the count, the rate and the time left, and one
line when it ends. Both offer the part of tqdm's interface evalkit uses (``update``,
``set_postfix``, ``close``, use as a context manager or an iterable wrapper).
"""

from __future__ import annotations

import logging
import time
from typing import Any, Iterable, Iterator

log = logging.getLogger("evalkit.progress")

LOG_EVERY_S = 30.0
"""Seconds between two progress lines of one phase without a terminal."""


class LogProgress:
    """Progress as log lines: start, every :data:`LOG_EVERY_S` seconds, end."""

    def __init__(self, iterable: Iterable | None = None, total: int | None = None, desc: str = "",
                 unit: str = "it", every_s: float = LOG_EVERY_S, **_: Any):
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)  # type: ignore[arg-type]
        self.total, self.desc, self.unit, self.every_s = total, desc, unit, every_s
        self.n = 0
        self.postfix = ""
        self.t0 = self.last = time.perf_counter()
        self.closed = False
        log.info("%s: started%s", desc, f" ({total} {unit})" if total is not None else "")

    def _line(self, now: float) -> str:
        elapsed = now - self.t0
        rate = self.n / elapsed if elapsed > 0 else 0.0
        done = f"{self.n}/{self.total}" if self.total is not None else f"{self.n}"
        eta = ""
        if self.total is not None and rate > 0 and self.n < self.total:
            eta = f", about {(self.total - self.n) / rate:.0f} s left"
        post = f", {self.postfix}" if self.postfix else ""
        return f"{self.desc}: {done} {self.unit} in {elapsed:.0f} s ({rate:.2f} {self.unit}/s{eta}{post})"

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.perf_counter()
        if now - self.last >= self.every_s:
            self.last = now
            log.info("%s", self._line(now))

    def set_postfix(self, ordered_dict: dict | None = None, **kwargs: Any) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            log.info("%s: done, %s", self.desc, self._line(time.perf_counter()).split(": ", 1)[1])

    def __iter__(self) -> Iterator:
        try:
            for item in self.iterable or ():
                yield item
                self.update(1)
        finally:
            self.close()

    def __enter__(self) -> "LogProgress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def progress(iterable: Iterable | None = None, *, enabled: bool, **kwargs: Any) -> Any:
    """A tqdm bar when ``enabled`` (a terminal, or ``progress=true``), else log lines.

    Keyword arguments are tqdm's (``total``, ``desc``, ``unit``, ``initial``, ``leave``).
    """
    if enabled:
        from tqdm.auto import tqdm

        return tqdm(iterable, **kwargs)
    initial = kwargs.pop("initial", 0)
    bar = LogProgress(iterable, **kwargs)
    bar.n = initial
    return bar
