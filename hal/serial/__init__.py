"""The rheostat motor controller on a serial line (pyserial): protocol, driver, device simulator.

``hal.serial.params`` (the config section) imports no driver library; ``hal.serial.backend``
(pyserial) is imported only when the drive is built. See ``hal.serial.protocol`` for the frames.
"""
