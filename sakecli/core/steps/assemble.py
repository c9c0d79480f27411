"""The assemble step (paper §2.5, Eq. 2): the global quadratic form Q from the local bases."""

import numpy as np

from .. import assemble as _assemble
from .. import steps
from ..policy import LARGE


def step_assemble(index, basis):
    """Q (m x m CSR) from regular neighborhoods and their affine-kernel bases."""
    n = index.shape[0]
    return _assemble.assemble_q(*_assemble.regular_layout(index, basis), n)


def compute_assemble(index, basis, report):
    """The sparse quadratic form Q of the neighborhoods; (datasets, attrs) of the assemble schema."""
    if index.shape[0] >= LARGE:
        report.log(f"  assembling Q from {index.shape[0]} neighborhoods of {index.shape[1]} points")
    Q = steps.step_assemble(index, basis)
    return {
        "data": Q.data,
        "indices": Q.indices.astype(np.int64),
        "indptr": Q.indptr.astype(np.int64),
        "shape": np.asarray(Q.shape, np.int64),
    }, {"nnz": int(Q.nnz)}
