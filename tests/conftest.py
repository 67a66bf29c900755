import os

# the sim and tests are single-threaded by design: no BLAS/OpenCV oversubscription on 2 cores
os.environ.setdefault("OMP_NUM_THREADS", "1")
