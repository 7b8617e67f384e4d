"""The sweep layer: design studies, many full plans of one scenario with some keys varied.

A sweep file (:mod:`.spec`) names a base scenario and axes (scenario keys with the values
they take), combined as a grid or zipped; every point is a whole scenario, validated by the
scenario parser before anything runs, and planned with :func:`kamambare.gait.plan_cycle` and
summarised from :func:`kamambare.output.results.build_results` (:mod:`.point`).  The points
run on Dask distributed (:mod:`.engine`): a LocalCluster on this machine, or a cluster
started with ``dask scheduler`` / ``dask worker``.  The results are one table, a row a point
(:mod:`.table`), and its pictures (:mod:`.plots`); :mod:`.command` is ``kamambare sweep``.

May import: ``kamambare.gait``, ``kamambare.output``, ``kamambare.robot``, ``kamambare.errors``,
``kamambare.parallel``, ``kamambare.progress``; only the command line builds on it.
"""
