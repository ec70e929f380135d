"""Time-of-flight estimation for the OA and US echoes of a DMDSM pulse (paper eq. 1-3) and per-
modality surface points with covariance (eq. 2, 4).
"""
