"""The monotonically weighted NMPC (Section IV): the optimal-control problem, its solvers, the
adaptive horizon (:mod:`.horizon`), the stability checks (:mod:`.stability`) and the
receding-horizon controller, kept apart."""
