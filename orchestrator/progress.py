"""The one progress display of the project: a tqdm bar on stderr, for a run (simulated time)
and for a study (cases)."""

from __future__ import annotations

import sys


def bar(total: float, *, unit: str, desc: str | None = None, enabled: bool = True,
        bar_format: str | None = None):
    """A tqdm bar on stderr of ``total`` ``unit`` (disabled: every call a no-op)."""
    import shutil

    from tqdm import tqdm

    # the terminal's size at the start: a pseudo-terminal without one reports 0 x 0, with
    # which tqdm would hide the bar (0 rows)
    size = shutil.get_terminal_size((80, 24))
    return tqdm(total=total, unit=unit, desc=desc, file=sys.stderr, disable=not enabled,
                ncols=min(size.columns or 80, 100), nrows=size.lines or 24, leave=True,
                bar_format=bar_format, mininterval=0.2)


class TimeBar:
    """A run's bar in simulated time [s]: ``update(t)`` with the time reached."""

    def __init__(self, t_end: float):
        self._bar = bar(round(float(t_end), 3), unit="s",
                        bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s simulated "
                                   "[{elapsed}<{remaining}]")
        self._t = 0.0

    def update(self, t: float) -> None:
        t = min(float(t), self._bar.total)
        if t > self._t:
            self._bar.update(t - self._t)
            self._t = t

    def close(self) -> None:
        self._bar.close()


class CaseBar:
    """A study's bar in cases: ``update(failed)`` after each case, the failed ones counted."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled and total > 0
        self.done = self.failed = 0
        self._bar = bar(total, unit="case", enabled=self.enabled)

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += bool(failed)
        if self.failed:
            self._bar.set_postfix_str(f"{self.failed} failed", refresh=False)
        self._bar.update(1)

    def close(self) -> None:
        self._bar.close()
