"""Design-time tools: the paper's design steps as code (Ning et al. 2018).

- :mod:`regenctl.studies.design.hinf`: the state-feedback H-infinity synthesis of Eq. 15-20 (an LMI
  solved with cvxpy + Clarabel), and an independent closed-loop H-infinity norm (Hamiltonian
  bisection, cross-checked by a frequency sweep) to check the solver's gamma.
- :mod:`regenctl.studies.design.identify`: identification of the equivalent stiffness and damping
  per test, Table 2 (Eq. 11-12) and the integrated model's main parameters (Eq. 1-10) from
  force-displacement test records, and of the rheostat motor's rate limit from a step test.
- :mod:`regenctl.studies.design.records`: reading and writing those records (CSV), and a generator
  that produces them from the simulated seat so that identification round-trips.
- :mod:`regenctl.cli.design`, :mod:`regenctl.cli.identify`: the ``regenctl design`` and
  ``regenctl identify`` commands.

None of this is on the daemon's import path: cvxpy (the optional extra ``regenctl[design]``)
and matplotlib (``regenctl[plots]``) are imported only inside the functions that need them.
"""
