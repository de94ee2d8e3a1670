"""The paper's baseline optimizer (MDPSO, paper section 3.3.3) for the pair, the bump and the mixed
maneuver.
"""
