"""What runs in the vehicle daemon: the composition root, the config, the controller core, the
fixed-rate loop, telemetry, the event log and the service concerns.

Nothing here imports :mod:`regenctl.studies` or :mod:`regenctl.cli` (checked by
``tests/regenctl/test_layering.py``): the desk tools sit above the runtime, never beside it.
"""
