"""Geometry (a pure layer): coverage lattice, Dubins paths, biarcs, splinegons.

No I/O, no clock: numpy arrays in and out, batched over many inputs.
"""
