"""The assemble step (paper §2.5, Eq. 2): the global quadratic form Q from the local bases."""

from .. import assemble as _assemble


def step_assemble(index, basis):
    """Q (m x m CSR) from regular neighborhoods and their affine-kernel bases."""
    n = index.shape[0]
    return _assemble.assemble_q(*_assemble.regular_layout(index, basis), n)
