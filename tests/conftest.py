import os

# The tests' matrices are tiny: a threaded BLAS only adds thread hand-offs (a retune's Riccati solves
# measured ~100 ms with OpenBLAS's threads on 2 loaded cores, ~2 ms on one), as the CLI's sweeps know
# (cli._one_blas_thread). Set before numpy is first imported; a value the caller set is kept.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # not OMP: numba's threads are the tests' own
    os.environ.setdefault(_var, "1")

import matplotlib

matplotlib.use("Agg")  # tests never open windows
