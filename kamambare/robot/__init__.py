"""The robot layer: the Kamambaré as built (xacro → URDF → Pinocchio), its numbers with their
sources, and the thesis's kinematics (ch. 2–3): closed forms, Jacobians, singularities, mobility.

May import: ``kamambare.errors`` and ``kamambare.progress`` only. Everything else builds on it.
"""
