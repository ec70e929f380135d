"""Maximum-likelihood fusion of OA and US surface points (paper eq. 5-6) and Gaussian-process
implicit-surface contour with a thin-plate kernel.
"""

from dmdsm_common.threads import default_one_blas_thread

default_one_blas_thread()  # before numpy loads OpenBLAS; see dmdsm_common.threads
