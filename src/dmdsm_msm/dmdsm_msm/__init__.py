"""Material and structure mapping: BOSS classification of pulses, local noise filtering (paper eq.
7-8) and medium boundary search with PAM and SVM (eq. 9-13).
"""
