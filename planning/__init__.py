"""Mission model, STL specification, task assignment, motion primitives, optimiser, plan files.

Imports neither :mod:`vehicles` nor :mod:`executor`.
"""
