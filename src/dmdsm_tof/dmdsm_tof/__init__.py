"""Time-of-flight estimation for the OA and US echoes of a DMDSM pulse (paper eq. 1-3) and per-
modality surface points with covariance (eq. 2, 4).
"""

from dmdsm_common.threads import default_one_blas_thread

default_one_blas_thread()  # before numpy loads OpenBLAS; see dmdsm_common.threads
