"""A plan checked against an independent computation: its stages replayed through
Pinocchio's constrained dynamics (``kamambare simulate``).

May import: output, mechanics, robot, errors, progress.
"""
