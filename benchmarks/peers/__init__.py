"""Independent reference solvers (peers) for jaxmpc's OCPs; used by tests and benchmarks."""
