"""Developer tooling: the demo, real-time board processes, brokers for tests and the demo,
the MicroPython VM runner and checks, workspace analysis, platform figures."""
