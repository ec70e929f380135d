"""DMDSM sensor driver: serial wire protocol, pyserial driver node, physics-grounded sensor
simulator and virtual serial device, rosbag2 MCAP recorder and player.
"""

from dmdsm_common.threads import default_one_blas_thread

default_one_blas_thread()  # before numpy loads OpenBLAS; see dmdsm_common.threads
