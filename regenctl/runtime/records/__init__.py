"""The telemetry row as messages for the tools engineers use (Foxglove, MCAP, asammdf).

* :mod:`.messages`: the JSON message of one row and its JSON schema, generated from
  :mod:`regenctl.runtime.telemetry.schema`, with the topic names. One definition for the live view
  (:mod:`regenctl.runtime.view`, in the daemon) and the MCAP records that ``regenctl export``
  writes at the desk (:mod:`regenctl.studies.export`), so a layout made on one opens the other.

Standard library only: the daemon imports this when the live view is on.
"""
