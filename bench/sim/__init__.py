"""The simulated bench: the doubles wired to one physical world, and in-process recording synthesis."""
