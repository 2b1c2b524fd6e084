"""What a run is told: the procedure, the bench config, the sim config and the acceptance spec."""
