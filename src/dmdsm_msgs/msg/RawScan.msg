# One laser pulse of a DMDSM pretouch sensor: the transducer's voltage time series and the
# sensor pose latched at the laser trigger.
#
# header.stamp:    laser trigger time (acquisition clock)
# header.frame_id: base frame {B} in which position/direction are expressed
std_msgs/Header header
uint64 seq                      # pulse counter from the device; gaps mean lost pulses
uint32 scan_id                  # trajectory index within the current object scan
float64 sample_rate             # f_s [Hz]; sample 0 is at the trigger
float32[] voltage               # o_i, M samples [V]
geometry_msgs/Point position    # p_i in {B} [m]
float64[9] position_covariance  # Sigma_p,i, row-major [m^2]
geometry_msgs/Vector3 direction # v_i, unit beam direction in {B}
float64[9] direction_covariance # Sigma_v,i, row-major [1]
