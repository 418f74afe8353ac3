"""What a command is doing, on stderr: on a terminal a live bar for every step that takes
longer than a second, otherwise (CI logs, pipes) one plain line per step with its duration.

`Steps.begin(what)` ends the step before it and starts the next, so the library can announce
its stages through a plain `on_step(what)` callback without knowing how they are shown.
"""

from __future__ import annotations

import sys
import threading
import time
from types import TracebackType
from typing import IO

# A step shorter than this shows no bar on a terminal (it would only flicker).
BAR_DELAY_S = 1.0
REFRESH_S = 0.25


class Steps:
    """The steps of one command; use as a context manager so the last step ends too."""

    def __init__(self, stream: IO[str] | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._what: str | None = None
        self._t0 = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def begin(self, what: str) -> None:
        """End the current step (if any) and start `what`."""
        self.end()
        self._what, self._t0 = what, time.perf_counter()
        if self.tty:
            self._stop.clear()
            self._thread = threading.Thread(target=self._bar, args=(what,), daemon=True)
            self._thread.start()

    def end(self) -> float:
        """End the current step and print its line; returns its duration (s)."""
        if self._what is None:
            return 0.0
        elapsed = time.perf_counter() - self._t0
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        if not self.tty or elapsed >= BAR_DELAY_S:
            print(f"flowodom: {self._what}: {elapsed:.1f} s", file=self.stream, flush=True)
        self._what = None
        return elapsed

    def _bar(self, what: str) -> None:
        if self._stop.wait(BAR_DELAY_S):
            return
        from tqdm import tqdm

        # No total: a stage reports no fraction, so the bar says what runs and for how long.
        with tqdm(bar_format="{desc}", file=self.stream, leave=False) as bar:
            while True:
                bar.set_description_str(
                    f"flowodom: {what}: {time.perf_counter() - self._t0:.0f} s", refresh=True
                )
                if self._stop.wait(REFRESH_S):
                    return

    def __enter__(self) -> Steps:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if kind is None:
            self.end()
        elif self._thread is not None:
            # An error ends the command with its own line: the unfinished step says nothing.
            self._stop.set()
            self._thread.join()
            self._thread = None

    def __call__(self, what: str) -> None:
        self.begin(what)
