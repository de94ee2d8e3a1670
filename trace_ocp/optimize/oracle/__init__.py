"""Dense-grid reference optima, independent of every optimizer: the pair (SC/DC/AC) and the bump.
"""
