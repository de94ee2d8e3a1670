"""The online decision (paper Fig. 3) and its evaluation: one UAV's decision from its own view
(decide.py, with policy.py and bump_rows.py), the onboard C binding (onboard.py), ORCA as a
baseline (orca.py), and the closed-loop evaluation (the evaluate/ package).
"""
