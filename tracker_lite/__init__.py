"""tracker-lite: Tracker (DreamerV2 extended to tracking control) for a soft finger exoskeleton."""

import os as _os

# The learner's matrices are small: BLAS threads cost more than they give and spin on a Pi
# One thread unless the user chose otherwise; this must
# run before numpy is first imported, which is why it lives here.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
