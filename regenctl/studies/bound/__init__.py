"""The comfort bound: the clairvoyant optimum of the resistance sequence (``regenctl bound``).

* :mod:`.optimum`: the problem, its L-BFGS-B search and the comparison row.
* :mod:`.kernels`: the plant's forward step and its adjoint (numba).
"""
