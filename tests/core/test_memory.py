"""Memory bounds: the local stage works in chunks; assembly never holds n (K+1)^2 triplets."""

import subprocess
import sys
import textwrap

from sakecli.core import local as core_local
from sakecli.core import steps
from sakecli.data.generators import swiss_roll


def test_local_stage_works_in_chunks(monkeypatch):
    X, _ = swiss_roll(1000, seed=0)
    g = steps.step_graph(X, 10)
    nb = steps.step_neighborhoods(g["graph"], 12)
    sizes = []
    real = core_local.local_geometry

    def spy(gram, members, *a, **k):
        sizes.append(gram.shape)
        return real(gram, members, *a, **k)

    monkeypatch.setattr(core_local, "local_geometry", spy)
    steps.step_local(X, nb["index"], g["graph"], 2, chunk_size=128)
    assert max(s[0] for s in sizes) == 128 and sum(s[0] for s in sizes) == 1000
    assert all(s[1:] == (13, 13) for s in sizes)  # O(chunk K^2) working set, never n x n


def test_assembly_fits_where_triplets_would_not():
    # 200k banded neighborhoods of 21 points: COO triplets would need 200k * 441 * 24 B = 2.1 GB;
    # the row-wise assembly runs under an address-space cap of 1.2 GB above what the inputs need.
    code = textwrap.dedent("""
        import resource, numpy as np
        from sakecli.core.assemble import assemble_q, regular_layout
        n, m = 200000, 21
        index = (np.arange(n)[:, None] + np.arange(m)[None, :]) % n
        basis = np.linalg.qr(np.random.default_rng(0).standard_normal((m - 1, 2)))[0]
        basis = np.broadcast_to(basis, (n, m - 1, 2)).copy()
        assemble_q(*regular_layout(index[:1000], basis[:1000]), n)  # compile / warm up first
        vm = int([l for l in open('/proc/self/status') if l.startswith('VmSize')][0].split()[1]) * 1024
        resource.setrlimit(resource.RLIMIT_AS, (vm + 1200 * 2**20, resource.RLIM_INFINITY))
        Q = assemble_q(*regular_layout(index, basis), n)
        print(Q.nnz)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert int(out.stdout.split()[-1]) == 200000 * 41
