# Names of the material/structure classes of the MSM map. The label value of a point in
# /dmdsm/msm/map is an index into names. Published transient-local.
# A name is a material (e.g. "aluminum") or a wall material and what lies behind it,
# separated by "|" (e.g. "pet|air", "pet|water").
std_msgs/Header header
string[] names
