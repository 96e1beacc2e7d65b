"""The semi-supervised VLA adaptation benchmark harness."""

import os

# OpenMP threads that find no work spin before they sleep (libgomp's default). Two torch jobs on
# one machine (a sweep's workers, a test beside a sweep) then burn each other's cores in those
# spins: a cell ran 16-25x slower beside another. Sleeping at once costs a lone job little
# (benchmarks/bench_concurrency.py measures both). Set before torch loads libgomp; an explicit
# OMP_WAIT_POLICY of the user's wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
