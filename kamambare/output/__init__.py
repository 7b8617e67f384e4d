"""The output layer: results.json (schema ``kamambare.plan/1``), the thesis's figures and the
Meshcat replay page, all from planned stages or from a results file.

May import: ``kamambare.optimise.stage_result``, ``kamambare.robot``, ``kamambare.parallel``,
``kamambare.errors``, ``kamambare.progress``; never the planner.
"""
