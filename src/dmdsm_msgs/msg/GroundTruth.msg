# Simulator ground truth of one pulse, matched to RawScan by seq.
#
# header: same stamp and frame_id as the RawScan of this pulse
std_msgs/Header header
uint64 seq                        # pulse counter, equal to RawScan.seq
geometry_msgs/Point surface_point # first surface hit by the noise-free beam, in {B} [m]; NaN if no hit
bool hit                          # true if the beam hits an object
uint32 label                      # index of the true class in the scene's class list
string label_name                 # true class name, e.g. "pet|water" (empty if no hit)
float64 tof_oa                    # true one-way OA time of flight [s]; NaN where there is no OA echo
float64 tof_us                    # true round-trip US time of flight [s]; NaN where there is no US echo
# Added fields (not in SPEC section 4):
float64 distance                  # true sensor-to-surface distance along the beam [m]; NaN if no hit
bool in_range                     # false if the distance is outside the sensor's working stand-off range
uint32 scan_id                    # trajectory index, equal to RawScan.scan_id
