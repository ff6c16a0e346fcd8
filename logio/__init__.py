"""Log I/O for both sides: one MCAP writer with one background writer thread
(logio.writer), one reader (logio.reader) with its record decoding (logio.records) and
the fast column path (logio.columns), recovery of a log whose writer was killed
(logio.recover), one exception tree (logio.errors).

Imports only the standard library, mcap, orjson, numpy and protocol (never gcs or sitl):
the GCS recorder and the SITL's onboard log are both built on it
(docs/architecture.md, "The logs").
"""
