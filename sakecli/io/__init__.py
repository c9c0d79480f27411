"""Files: the HDF5 artifacts (schemas, atomic writes, ownership), loaders, row sources, images and meshes.

Layer: ``io`` sits on :mod:`sakecli.core`; the core never imports it.
"""
