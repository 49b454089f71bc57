# The simulated seat with its end stops moved out to +-0.2 m: the paper's idealised models
# (Eq. 1-14 have no stroke limit). Use it to compare with the paper's Fig. 15, whose 30 mm sweep
# drives a 50 Ohm seat far past the real +-60 mm stroke. Everything else as config/sim.yaml.
hal:
  sim:
    plant: integrated
    seed: 1
    integrated:
      end_stops: {lo_m: -0.2, hi_m: 0.2}
    simplified:
      end_stops: {lo_m: -0.2, hi_m: 0.2}
    sensors:                # a laser with the range for that stroke (the default reads +-70 mm)
      deflection: {range_lo: -0.25, range_hi: 0.25}
    excitation:
      kind: sweep
telemetry:
  path: telemetry/wide-stroke.csv
