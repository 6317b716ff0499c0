"""Progress of long steps: one implementation to use for every long stage (today: the priors'
patch batches in ``prs remesh`` and ``prs demo``; the data, bench and training loops still
print their own per-item lines).

:class:`Progress` shows counts, rate and ETA. On a terminal it redraws one line; when the stream
is not a TTY (CI logs, pipes) it prints plain lines: one at the start, then at most one every
``plain_every`` seconds or 25 % of the work, and one at the end. ``enabled=False`` (the CLI's
``-q``) prints nothing. Written here rather than taken from tqdm because tqdm redraws with
carriage returns in non-TTY logs too, and the plain-line mode is what our CI logs need.
"""

from __future__ import annotations

import sys
import time


def _fmt_seconds(s: float) -> str:
    if s != s or s == float("inf"):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


class Progress:
    """``with Progress(total, "priors") as bar: ... bar.update(k)``; or :func:`track`."""

    def __init__(self, total: int, desc: str, *, stream=None, enabled: bool = True, unit: str = "",
                 plain_every: float = 30.0, clock=time.perf_counter):
        self.total = max(int(total), 0)
        self.desc = desc
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.unit = unit
        self.plain_every = plain_every
        self.clock = clock
        self.done = 0
        self._closed = False
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._t0 = clock()
        self._last_plain = -1.0
        self._last_quarter = 0

    def __enter__(self):
        self._t0 = self.clock()
        if self.enabled and not self.tty:
            self._print(f"{self.desc}: 0/{self.total}{self.unit} ...")
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def line(self) -> str:
        """The status line: ``desc 12/40 [###.......] 3.1/s ETA 9s``."""
        el = max(self.clock() - self._t0, 1e-9)
        rate = self.done / el
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(20 * frac) + "." * (20 - int(20 * frac))
        return (f"{self.desc} {self.done}/{self.total}{self.unit} [{bar}] {rate:.1f}/s "
                f"ETA {_fmt_seconds(eta)}, {_fmt_seconds(el)} elapsed")

    def update(self, n: int = 1) -> None:
        self.done = min(self.done + int(n), self.total) if self.total else self.done + int(n)
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r" + self.line())
            self.stream.flush()
            return
        now = self.clock()
        quarter = int(4 * self.done / self.total) if self.total else 0
        if quarter > self._last_quarter and quarter < 4 or now - max(self._last_plain, self._t0) >= self.plain_every:
            self._last_quarter = max(self._last_quarter, quarter)
            self._print(self.line())

    def close(self) -> None:
        if not self.enabled or self._closed:
            return
        self._closed = True
        if self.tty:
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()
        else:
            self._print(self.line() + " done")

    def _print(self, text: str) -> None:
        self._last_plain = self.clock()
        print(text, file=self.stream, flush=True)


def track(iterable, total: int, desc: str, **kw):
    """Iterate ``iterable`` (of ``total`` items) while showing a :class:`Progress`."""
    with Progress(total, desc, **kw) as bar:
        for item in iterable:
            yield item
            bar.update(1)


__all__ = ["Progress", "track"]
