"""Progress of a sweep: a tqdm bar over chunks on a TTY (or when forced), else one log line
per chunk; an experiment's iteration bar (:func:`iteration_bar`); and the default status logger
(stderr)."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress", "iteration_bar", "stderr_log"]


class Progress:
    """A tqdm bar over chunks on a TTY (or when forced), else one log line per chunk."""

    def __init__(self, total: int, done: int, progress, log):
        self.total, self.done, self.log, self.t0 = total, done, log, time.perf_counter()
        self.bar = None
        self.lines = False
        if progress is True or (progress is None and sys.stderr.isatty()):
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=done, unit="chunk", desc="sweep", leave=True, file=sys.stderr)
        elif progress is None:
            self.lines = True

    def update(self, chunk, point, seconds: float, trials_run: int):
        self.done += 1
        if self.bar is not None:
            self.bar.set_postfix_str(f"{point.name} c{chunk.index} {seconds:.1f}s", refresh=False)
            self.bar.update(1)
        elif self.lines:
            el = time.perf_counter() - self.t0
            self.log(f"chunk {self.done}/{self.total} {chunk.key} ({point.name}, chunk {chunk.index + 1}/"
                     f"{len(point.chunks)}, {chunk.trials} trials) {seconds:.2f} s; {trials_run / el:.2f} trials/s")

    def close(self):
        if self.bar is not None:
            self.bar.close()


def iteration_bar(progress, total: int, desc: str):
    """An experiment's bar over its iterations: ``(bar, owned)``.

    Args:
        progress: ``None`` (a tqdm bar on a TTY only), ``True`` (always), ``False`` (never) or a
            bar of the caller's (returned as is, not owned).
        total: iterations the bar counts.
        desc: the bar's label (the experiment's name).

    Returns:
        ``(bar or None, owned)``: ``owned`` says the caller made it and must close it.
    """
    if progress is False:
        return None, False
    if progress is None or progress is True:
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit="it", disable=None if progress is None else False,
                    leave=False), True
    return progress, False


def stderr_log(msg: str) -> None:
    """Print a status line ``[sweep] msg`` to stderr."""
    print(f"[sweep] {msg}", file=sys.stderr, flush=True)

