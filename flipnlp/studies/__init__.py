"""Many solves: batches on a pool or Dask, sweeps, Pareto fronts, the Adam-Ipopt cross-check, the closed loop."""
