"""The dmdsm command line (simulate, process, run, record, play, train, plot), the offline pipeline
and the live graph runner with default parameter files.
"""

from dmdsm_common.threads import default_one_blas_thread

default_one_blas_thread()  # before numpy loads OpenBLAS; see dmdsm_common.threads
