"""CAN backend of the HAL: python-can for the bus, cantools and ``config/seat.dbc`` for frames.

Modules (import what you need; this package imports nothing):

* :mod:`hal.can.params` -- the ``hal.can`` config section (cheap: no python-can, no cantools);
* :mod:`hal.can.codec` -- encode/decode with cantools, alive counter, CRC-8 J1850, counters;
* :mod:`hal.can.bus` -- one python-can bus: non-blocking drain, re-open after errors, recording;
* :mod:`hal.can.receiver` -- latest value and health of each channel (freshness, range);
* :mod:`hal.can.backend` -- ``create(role, params, ctx)``: CanSensorSource, CanRheostatDrive;
* :mod:`hal.can.node` -- SeatCanNode, the seat's side of the bus (the bench's plant process);
* :mod:`hal.can.replay` -- a SensorSource fed from a recorded trace, and a recording drive.
"""
