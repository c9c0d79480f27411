"""Content digests (16-byte blake2b, hex): of text, of a file's bytes, of JSON-able parts.

Every fingerprint sakecli records (data files, input meshes, module sources,
config hashes) is one of these, so two records of the same content agree.
"""

import hashlib
import json

#: bytes read at a time when a file is hashed
FILE_BLOCK = 1 << 22


def hasher():
    """A fresh blake2b of the digest size every fingerprint uses."""
    return hashlib.blake2b(digest_size=16)


def feed_file(h, path):
    """Update the hasher ``h`` with the bytes of the file at ``path``, block by block."""
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(FILE_BLOCK), b""):
            h.update(block)
    return h


def file_digest(path):
    """Hex digest of a file's bytes."""
    return feed_file(hasher(), path).hexdigest()


def bytes_digest(data):
    """Hex digest of bytes (the same as :func:`file_digest` of a file holding them)."""
    h = hasher()
    h.update(data)
    return h.hexdigest()


def text_digest(text):
    """Hex digest of a string (UTF-8)."""
    h = hasher()
    h.update(text.encode())
    return h.hexdigest()


def json_digest(*parts):
    """Hex digest of JSON-able parts, keys sorted (anything else by its str)."""
    return text_digest(json.dumps(parts, sort_keys=True, default=str))
