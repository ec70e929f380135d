"""Maximum-likelihood fusion of OA and US surface points (paper eq. 5-6) and Gaussian-process
implicit-surface contour with a thin-plate kernel.
"""
