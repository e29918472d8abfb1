"""Wiring: jobs that read inputs, call the physics, and write outputs with provenance.

Where a job lives: a domain that reads and writes files owns its job (``weather/station.py``
for ``dirtcone weather``, ``timelapse/process.py`` for ``stabilize``/``track``); the physics
(:mod:`dirtcone.model`) reads no files, so its jobs live here (``melt_job``, ``cone_job``,
``cone_fit_job``, ``simulate_job``).

``dirtcone run`` is split by concern:

- :mod:`~dirtcone.pipeline.outputs`: every file a run writes, one ``Output`` each, with
  what it holds;
- :mod:`~dirtcone.pipeline.stages`: one function per stage and its ``Stage`` declaration
  (what it runs after, the site-file tables and files it reads, the files it writes);
- :mod:`~dirtcone.pipeline.graph`: the task graph built from the declarations, and its loop;
- :mod:`~dirtcone.pipeline.preflight`: every check made before anything is written;
- :mod:`~dirtcone.pipeline.run`: the run (lock, log, scheduling, provenance);
- :mod:`~dirtcone.pipeline.tasks`: the entity-task runner under the run and under
  ``dirtcone sweep``.
"""
