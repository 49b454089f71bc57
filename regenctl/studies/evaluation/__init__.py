"""Ride-comfort evaluation on plain numpy arrays (simulation output or recorded telemetry).

* :mod:`.iso2631`: ISO 2631-1 Wk/Wd weightings, a_w (FW-RMS), MTVV, VDV, crest factor, the
  SEAT and VDV ratios, and :func:`ride_metrics` with every Table 3 figure (paper Eq. 25).
* :mod:`.transmissibility`: seat/floor transmissibility from random excitation (H1 and
  coherence) and from sine dwells.
* :mod:`.runs`: the figures of one run from its true record.
* :mod:`.compare`: runs controllers on one seeded scenario (``regenctl evaluate``), best fixed.
* :mod:`.report`: the tables (Table 3 / Table 4 layout, the paper's figures) and names.
* :mod:`.analysis`: the same figures from a recorded telemetry CSV (``regenctl analyze``).
* :mod:`.plots`: comparison PNGs per controller (imports matplotlib only when drawing).

The metric modules (iso2631, transmissibility, report, plots) import nothing else of
regenctl but the weightings' definitions (:mod:`regenctl.runtime.control.weighting`); compare
and analysis orchestrate runs and files. The package imports nothing itself: import the module
you use.
"""
