"""The online decision (paper Fig. 3): one UAV's decision from its own view, the onboard C binding,
ORCA,
and the closed-loop evaluation.
"""
