"""Planning on a Ray cluster: warm planner actors behind a bounded queue, sweeps as Ray tasks, a test cluster."""
