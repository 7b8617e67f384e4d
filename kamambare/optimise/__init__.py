"""The optimisation layer (thesis ch. 5): per-joint QPs, the outer fixed point and its
certificate, the coupled SQP, the choice between them (:mod:`.method`) and the t_f rule.

May import: ``kamambare.mechanics``, ``kamambare.robot``, ``kamambare.errors``, ``kamambare.progress``. It knows stage
problems and loads, not gaits.
"""
