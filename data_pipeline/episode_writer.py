"""Episode files written by worker processes, so that compression overlaps the simulation.

Writing the `paper` dataset's 1,800 gzip-compressed episode files took 48 s of its 145 s
generation on one GPU, one file after another, while the accelerator waited. `EpisodeWriter`
hands each `write_episode` call to a pool of spawned processes (`data_pipeline.workers`) and
keeps at most a bounded number of episodes in flight. With `processes=0` it writes inline.

Every file is still written atomically by `write_episode`, and errors (a DatasetError naming the
file and field) are raised in the parent, at the latest by `wait()`. On leaving the `with` block
the writes already handed over are finished, also when the block raised, so nothing simulated is
lost.
"""

from __future__ import annotations

import collections
from concurrent.futures import Future

from data_pipeline.episode_file import write_episode
from data_pipeline.workers import spawn_pool


class EpisodeWriter:
    """`submit(path, **write_episode_kwargs)`, inline or in a worker; `wait()` for all of them."""

    def __init__(self, processes: int, max_pending: int | None = None):
        self._pool = spawn_pool(processes)
        # Each pending episode holds its arrays (a few MB) until a worker has taken them.
        self._max_pending = max_pending or 4 * max(processes, 1)
        self._pending: collections.deque[Future] = collections.deque()

    def submit(self, path, **fields) -> None:
        if self._pool is None:
            write_episode(path, **fields)
            return
        while len(self._pending) >= self._max_pending:
            self._pending.popleft().result()
        self._pending.append(self._pool.submit(write_episode, path, **fields))

    def wait(self) -> None:
        """Block until every submitted episode is on disk; raises the first write's error."""
        while self._pending:
            self._pending.popleft().result()

    def close(self) -> None:
        try:
            self.wait()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)

    # typing.Self would need Python 3.11; the package supports 3.10
    def __enter__(self) -> EpisodeWriter:  # noqa: PYI034
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        # Already raising: finish what was handed over, but do not mask the original error.
        try:
            self.close()
        except Exception as second:  # noqa: BLE001 (any failure is only a note on the first)
            exc.add_note(f"(an episode write failed as well: {second})")
