"""Material and structure mapping: BOSS classification of pulses, local noise filtering (paper eq.
7-8) and medium boundary search with PAM and SVM (eq. 9-13).
"""

from dmdsm_common.threads import default_one_blas_thread

default_one_blas_thread()  # before numpy loads OpenBLAS; see dmdsm_common.threads
