"""dem/: LIGGGHTS simulations of glass beads in a 3 mm tube section with a conical outlet (SPEC §6).

Layers (shared/STYLE.md):

- :mod:`dem.library` — thin ctypes binding of ``libliggghts.so.3`` (signatures in one block);
- :mod:`dem.engine` — :class:`~dem.engine.Engine`: commands, ``run``, zero-copy per-atom views;
- :mod:`dem.worker` — runs an engine in a child process; LIGGGHTS' exit/abort/crash →
  :class:`~dem.worker.EngineError` with the ERROR line and log tail;
- :mod:`dem.launcher` — the one launcher: a section in-process, in a worker, under MPI
  (:mod:`dem.mpirun`), checkpointed (:mod:`dem.checkpoint`);
- :mod:`dem.config` (TOML ↔ frozen dataclasses), :mod:`dem.geometry` (cone/plug STL, axis
  convention), :mod:`dem.deck` (deck as data), :mod:`dem.run` (protocol, cache, outputs),
  :mod:`dem.hooks` (StepHook contract), :mod:`dem.janssen`, :mod:`dem.output`.

dem imports only continuum/; what runs on top of it (the air coupling) is handed in as hooks.
"""
