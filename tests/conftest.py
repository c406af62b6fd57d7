"""Suite-wide set-up: the tests run with the BLAS threading the programs use (single-threaded), so
their round-off, and with it every closed loop, is the same however pytest was started."""

from planner.blas import use_single_thread_blas

use_single_thread_blas()
