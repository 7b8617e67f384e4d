"""The mechanics layer: what loads each motor. The DC motor and its exact zero-order hold,
the swing leg's dynamics (RNEA), the closed chain of the gripping legs and the load maps
(joint torques from a motion) the optimiser iterates on; contact and drive models go here.

May import: ``kamambare.robot``, ``kamambare.errors``, ``kamambare.progress``.
"""
