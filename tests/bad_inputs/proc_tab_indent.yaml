procedure: x
soak:
	duration: 1 min
