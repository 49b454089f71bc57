# regenctl on the hardware-in-the-loop bench: the daemon unchanged, the seat simulated in another
# process (`regenctl plant --config config/bench.yaml`) behind the real interfaces:
#   sensors on CAN (python-can udp_multicast on loopback: no vcan module here; on a machine with
#   vcan, `interface: socketcan` and `channel: vcan0` is the only change), the rheostat motor
#   controller on a serial line (a pty whose slave the plant symlinks at hal.serial.url).
# Both processes read this file: the daemon its loop/control/hal.can/hal.serial sections, the plant
# hal.sim (seat and road), hal.can, hal.serial and the loop's rate and phase (to publish on the
# daemon's grid).
loop:
  rate_hz: 100
  realtime_priority: 0
control:
  law: hinf
  gains: [4600.0, -600.0]
  fail_safe_ohm: 5.0
  rheostat:
    deg_per_ohm: 2.0
    rate_limit_deg_s: 1500.0  # as the simulated plant's (hal.sim.rheostat default)
hal:
  sensors: can
  rheostat: serial
  can:
    interface: udp_multicast
    channel: 239.74.163.9     # an IPv4 group and port used by this bench only
    bus_options: ["port=43179"]
    bitrate: 0
    dbc: config/seat.dbc
  serial:
    url: /tmp/regenctl-bench/rheostat   # the plant's pty, symlinked here
    baudrate: 115200
    reply_timeout_s: 0.004    # 1.74 ms on the line at 115200 8N1; the rest is the shared VM's
                              #   scheduling (the plant's motor controller is a thread)
    retries: 1                # started while >= 1.84 ms (line time + 0.1 ms) of the budget is
                              #   left: after a 4 ms timeout the retry gets the last ~4 ms
    cycle_budget_s: 0.008     # a command never holds the 10 ms cycle longer than this
  sim:                        # the seat the plant simulates: as config/sim.yaml
    plant: integrated
    dt_s: 0.001
    seed: 2
    excitation:
      kind: random
      random:
        iso_class: C
        speed_kmh: 34.0
        low_cut_cpm: 0.01
        envelope_cpm: 5.0
        cabin: quarter_car
        body_freq_hz: 2.0
        body_damping: 0.3
        wheel_freq_hz: 10.0
        mass_ratio: 0.15
        scale: 1.01
telemetry:
  enabled: true
  path: telemetry/bench.csv
  rotate_mb: 100
  keep: 5
logging:
  level: info
  format: json
