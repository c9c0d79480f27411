"""The runs: configs, the stage table, the artifact store, the runner, the run cache and the engine.

Layer: ``run`` drives :mod:`sakecli.core` through :mod:`sakecli.io`; nothing below it imports it.
"""
