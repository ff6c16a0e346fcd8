"""Transitional alias of tests/gcs_procs.py (no tests here) for the two importers not yet moved
(tests/test_gcs_hostile.py, tests/test_gcs_fuzz.py); delete this file once they import `gcs_procs`."""

from gcs_procs import SHORT_PAPER_1, free_udp_port, run_gcs, start_sitl, wait_until

__all__ = ["SHORT_PAPER_1", "free_udp_port", "run_gcs", "start_sitl", "wait_until"]
