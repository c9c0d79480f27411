"""The front ends a user types or opens: the ``sake`` command, its plots and its pages.

Layer: ``cli`` reads a config through :mod:`sakecli.run` and prints; it holds no numerics.
"""
