"""The paper's experiments (Section VI): the metric, the specs, the runner, the sweeps.

* :mod:`pinnvs.experiments.metrics` -- %DTW (the paper's tracking metric) and the RMS error;
* :mod:`pinnvs.experiments.spec` -- one experiment as a frozen, hashable spec with a stable key;
* :mod:`pinnvs.experiments.store` -- results on disk, keyed by the spec and the code;
* :mod:`pinnvs.experiments.runner` -- spec -> model -> flight -> metrics (cached);
* :mod:`pinnvs.experiments.sweep` -- many specs on Dask, resumable;
* :mod:`pinnvs.experiments.paper` -- the paper's grids and printed numbers, and its arithmetic;
* :mod:`pinnvs.experiments.cli` -- ``python -m pinnvs reproduce``;
* :mod:`pinnvs.experiments.hidden` -- simulated flights with hidden effects, for the diagnosis;
* :mod:`pinnvs.experiments.excite` -- the flights that excite them (steps, low hovers, sweeps).

Nothing is imported here, so that ``import pinnvs.experiments.metrics`` stays light.
"""
