# regenctl default configuration: the simulated seat in-process (laptop, CI, `make run`).
# Every key is optional; `regenctl check-config config/sim.yaml` prints all of them with units,
# bounds and meaning. Keys marked (live) there can change on a running daemon.
loop:
  rate_hz: 100              # Hz; the paper's rate, set by the rheostat motor's speed
  realtime_priority: 0      # SCHED_FIFO priority of the control thread (needs CAP_SYS_NICE)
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
  path: telemetry/regenctl.csv
  rotate_mb: 100
  keep: 5
logging:
  level: info
  format: json
