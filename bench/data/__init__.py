"""What a run leaves: the run store, the recording CSV, imports from other set-ups, and where outputs may be written."""
