# regenctl as the bench service (systemd/regenctl-bench.service): the daemon on the simulated
# seat in-process, under the unit's sandbox (no devices, no network). Install it as
# /etc/regenctl/regenctl-bench.yaml; check it with `regenctl check-config`.
# This is config/sim.yaml with the service's own paths: telemetry in the unit's StateDirectory
# (/var/lib/regenctl), the status socket at the default under systemd (RuntimeDirectory=:
# /run/regenctl/status.sock), the control thread at SCHED_FIFO 50 (the unit's LimitRTPRIO allows
# it; where the machine refuses it, the daemon logs realtime_degraded and runs on).
# (config/bench.yaml is the two-process hardware-in-the-loop bench: CAN over UDP multicast and a
# serial pty to `regenctl plant`; it needs the network the unit denies.)
loop:
  rate_hz: 100              # Hz; the paper's rate, set by the rheostat motor's speed
  realtime_priority: 50     # SCHED_FIFO of the control thread (LimitRTPRIO=90 in the unit)
control:
  law: hinf                 # hinf | skyhook | fixed | lq | plan
  mapping: closest          # closest (force nearest to u) | paper (Eq. 23 as written)
  gains: [4600.0, -600.0]   # K of u = K X (Eq. 18): N/m on h = zs - zv, N s/m on zs'
  fail_safe_ohm: 5.0        # Ohm commanded on any fault
  rheostat:
    deg_per_ohm: 2.0
    rate_limit_deg_s: 1500.0  # deg/s (docs/evaluation.md: Fig. 15 holds from ~1000; slow: 600)
hal:
  sensors: sim             # backend of the sensor samples: sim | can (hal.registry)
  rheostat: sim            # backend of the rheostat motor: sim | can | serial
  sim:
    plant: integrated       # integrated (Eq. 1-10) | simplified (Eq. 11-14)
    dt_s: 0.001             # plant's internal step
    seed: 2                 # the standard random scenario's seed (docs/evaluation.md)
    excitation:
      kind: random            # sine | sweep | bump | random | replay
      random:                 # the standard random scenario: ISO 8608 class C at 34 km/h through
        iso_class: C          # a 2 Hz quarter-car cab, floor FW-RMS (Wk) 1.118 m/s^2 as designed,
        speed_kmh: 34.0       # the level the paper's SEAT values imply (docs/evaluation.md)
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
  path: /var/lib/regenctl/telemetry/bench.csv
  rotate_mb: 100
  keep: 5
logging:
  level: info
  format: json
