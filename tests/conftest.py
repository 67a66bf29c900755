import os

# the sim and tests are single-threaded by design; keep BLAS/OpenCV from oversubscribing CI's 2 cores
os.environ.setdefault("OMP_NUM_THREADS", "1")
