"""Running a bench: the engine, step handlers, soaks, estimates, instruments, locks, safe state, guardian and resume."""
