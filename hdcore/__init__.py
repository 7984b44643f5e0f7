"""hdcore: the sparse engine, the networks, geometry, data and training (no HTTP; ``service`` is the app).

Importing the package limits OpenMP's spin-wait before torch can load libgomp (:mod:`hdcore.openmp`).
"""

from hdcore.openmp import limit_spin_wait as _limit_spin_wait

_limit_spin_wait()
