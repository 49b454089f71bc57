"""Telemetry: one row per control cycle.

* :mod:`.schema`: the row's columns, units, formats, limits and fault codes (one place).
* :mod:`.writer`: the batched background writer (:class:`~.writer.TelemetryWriter`), rotation,
  the one-writer lock.
* :mod:`.reader`: :func:`~.reader.read_telemetry`, the checked reader.
"""
