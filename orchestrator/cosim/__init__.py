"""Generic FMI co-simulation: the master, its slave wrapper and the closed-loop description."""
