"""Shared runtime infrastructure of the SITL and the GCS: real-time scheduling and key files.

Depends on `protocol` only (never on `gcs` or `sitl`), so both sides use one copy.
"""
