# regenctl on the vehicle computer: sensors on CAN (SocketCAN can0), the rheostat motor
# controller on a USB serial line. Install as /etc/regenctl/regenctl.yaml with the DBC beside it
# (see the README, "Installing the service"). Nothing here loads the simulated seat, so the daemon
# imports neither numba nor the plant and the unit can keep MemoryDenyWriteExecute=yes.
# `regenctl check-config config/regenctl.yaml` prints every key with its unit, bounds and meaning.
loop:
  rate_hz: 100
  realtime_priority: 50     # SCHED_FIFO for the control thread (the unit allows it)
control:
  law: hinf
  gains: [4600.0, -600.0]   # K of u = K X (Eq. 18): N/m on h = zs - zv, N s/m on zs'
  fail_safe_ohm: 5.0        # Ohm commanded on any fault and when the daemon stops
  rheostat:
    deg_per_ohm: 2.0
    rate_limit_deg_s: 600.0   # the real motor's: measure it (regenctl identify, step test)
hal:
  sensors: can
  rheostat: serial
  can:
    interface: socketcan
    channel: can0
    bitrate: 500000         # set on the link by `ip link set can0 type can bitrate 500000`
    dbc: /etc/regenctl/seat.dbc
    absent: [rheostat_angle]  # the motor controller reports its angle on the serial line
  serial:
    url: /dev/ttyUSB0
    baudrate: 115200
telemetry:
  enabled: true
  path: /var/lib/regenctl/telemetry/regenctl.csv
logging:
  level: info
  format: json
