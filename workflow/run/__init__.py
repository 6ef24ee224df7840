"""The run: an analysis as a plan of tasks over chunks, and what carries it out.

In stage order: :mod:`.pipeline` plans the phases (samples, sampled bounds, vertices, Proposition 1,
falsification, refinement, requirements, sensitivity analysis) and :mod:`.tasks` holds their units of
work, pure functions of (store, configuration, chunk); :mod:`.executors` runs the tasks serially or on
a Dask ``distributed`` cluster (whose workers are forked from :mod:`.fork_server`); the phases of their
own are :mod:`.requirements` (the verdicts) and :mod:`.importance` (which parameter matters);
:mod:`.finished` tells a finished store's rerun before any cluster starts.
"""
