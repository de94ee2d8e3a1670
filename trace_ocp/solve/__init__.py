"""One encounter end to end (paper Fig. 3): detect, optimize, fly, label; two UAVs or N.
"""
