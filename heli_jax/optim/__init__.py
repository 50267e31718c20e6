"""Optimisation shared by the library's fits: the Levenberg-Marquardt core of the tuner and the identifier."""
