"""Suite-wide set-up.

- The tests run with the BLAS threading the programs use (single-threaded), so their round-off, and
  with it every closed loop, is the same however pytest was started.
- The heap that collecting the suite built (every package and test module imported, about 250 000
  objects the collector tracks) is frozen once collection is done. A full collection walks every
  tracked object: over that heap it stalled this one process, and the event loop of whichever daemon
  a test was running, for 0.4-0.7 s at a time beside a CPU-heavy process. A daemon is a process of its
  own with about 60 000 (`gcs run` in an experiments run). Frozen, the import-time objects are left out
  of every later collection; what the tests create is collected as usual.
"""

import gc

import pytest

from planner.blas import use_single_thread_blas

use_single_thread_blas()


def pytest_collection_finish(session: pytest.Session) -> None:
    gc.collect()
    gc.freeze()
