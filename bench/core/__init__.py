"""The foundation every layer builds on.

Errors, the clock, the input-file schema and readers, names, states, number format and the consoles.
"""
