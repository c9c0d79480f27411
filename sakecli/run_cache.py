"""The run folder's cache: earlier artifacts kept by their stage hash, and what was verified when.

Two things make a rerun cheap (DVC's run-cache and status are the model):

- **Restoring instead of recomputing.**  Every artifact a run writes is also
  hard-linked (no copy) as ``.sake-cache/<stage>-<hash>.h5``; a later run
  whose stage hash names an entry links it back into place instead of
  computing the stage, so toggling a key back (``local.smooth`` true -> false
  -> true) or going back to an earlier (k, K) pair recomputes nothing.  At
  most :data:`KEEP` entries per stage are kept (the least recently used go).
  A restored artifact is verified like any other before it is used.
- **Status without rereading.**  ``.sake-cache/verified.json`` records, per
  artifact, the (inode, size, mtime) at which its checksum was last verified;
  while they are unchanged the artifact is not read and rehashed again (the
  datasets are read when a stage needs them).  Any change of the file (an
  edit in place changes its mtime) means a full verification, as does
  ``sake run --verify``.

Nothing here is trusted beyond what it can check: an entry that is not a
regular file in a real folder, or whose provenance names another hash, is
ignored; a damaged or foreign ``verified.json`` is ignored (everything is
verified).
"""

import contextlib
import json
import os
import stat

from .artifacts import is_regular_file, read_provenance, read_small_file, temp_path
from .errors import SakeError

#: the cache folder inside a run folder
FOLDER = ".sake-cache"
#: entries kept per stage
KEEP = 3
#: the verification record in the cache folder, and the most bytes of it that are read
VERIFIED = "verified.json"
VERIFIED_BYTES = 1 << 16


class RunCache:
    """The cache of one run folder (see the module docstring)."""

    def __init__(self, output):
        self.output = output
        self.folder = os.path.join(output, FOLDER)
        self._verified = None

    def _usable(self, create=False):
        """True when the cache folder is a real folder of ours (created when asked)."""
        if create and not os.path.lexists(self.folder):
            with contextlib.suppress(OSError):
                os.mkdir(self.folder)
        try:
            return stat.S_ISDIR(os.lstat(self.folder).st_mode)
        except OSError:
            return False

    def entry(self, stage, config_hash):
        """The path of the entry of ``stage`` at ``config_hash``."""
        return os.path.join(self.folder, f"{stage}-{config_hash[:40]}.h5")

    # -- entries ---------------------------------------------------------
    def keep(self, stage, config_hash, path):
        """Link the artifact just written at ``path`` as the entry of (stage, hash); prune the stage's old entries."""
        if not self._usable(create=True):
            return
        target = self.entry(stage, config_hash)
        tmp = temp_path(target)
        try:
            if os.path.lexists(tmp):
                os.remove(tmp)
            os.link(path, tmp)
            os.replace(tmp, target)
        except OSError:  # a file system without hard links: no cache, nothing else changes
            with contextlib.suppress(OSError):
                os.remove(tmp)
            return
        self._prune(stage, keep=target)

    def restore(self, stage, config_hash, path):
        """Link the entry of (stage, hash) into ``path``; True when there was one to link.

        The caller verifies the restored artifact before using it.
        """
        entry = self.entry(stage, config_hash)
        if not self._usable() or not is_regular_file(entry):
            return False
        try:
            if read_provenance(entry)["config_hash"] != config_hash:
                return False
            tmp = temp_path(path)
            if os.path.lexists(tmp):
                os.remove(tmp)
            os.link(entry, tmp)
            os.replace(tmp, path)
            os.utime(entry)  # most recently used
        except (OSError, SakeError):  # an unreadable entry is no entry
            return False
        return True

    def _prune(self, stage, keep):
        """Remove the stage's entries beyond the KEEP most recently used, and temporaries left by a killed run."""
        entries = []
        for name in os.listdir(self.folder):
            path = os.path.join(self.folder, name)
            if name.startswith("."):  # a temporary link of a killed run (we hold the folder's lock)
                with contextlib.suppress(OSError):
                    os.remove(path)
            elif name.startswith(f"{stage}-") and name.endswith(".h5") and is_regular_file(path):
                entries.append((os.lstat(path).st_mtime_ns, path))
        entries.sort(reverse=True)
        for _, path in [e for e in entries if e[1] != keep][KEEP - 1:]:
            with contextlib.suppress(OSError):
                os.remove(path)

    # -- what was verified ---------------------------------------------------
    def verified(self, path):
        """The checksum ``path`` had when last verified, while it is unchanged since; else None."""
        record = self._records().get(os.path.basename(path))
        signature = _signature(path)
        if record is None or signature is None or list(record[:3]) != list(signature):
            return None
        return record[3]

    def record_verified(self, path, checksum):
        """Note that ``path`` (as it is now) has been verified to have ``checksum``."""
        signature = _signature(path)
        records = self._records()
        if signature is None or not self._usable(create=True):
            return
        records[os.path.basename(path)] = [*signature, checksum]
        target = os.path.join(self.folder, VERIFIED)
        if os.path.lexists(target) and not is_regular_file(target):
            return
        tmp = temp_path(target)
        with contextlib.suppress(OSError):
            with open(tmp, "w") as fh:
                json.dump(records, fh)
            os.replace(tmp, target)

    def _records(self):
        if self._verified is None:
            self._verified = _read_records(os.path.join(self.folder, VERIFIED)) if self._usable() else {}
        return self._verified


def _signature(path):
    """(inode, size, mtime in ns) of a regular file, or None."""
    try:
        info = os.lstat(path)
    except OSError:
        return None
    return (info.st_ino, info.st_size, info.st_mtime_ns) if stat.S_ISREG(info.st_mode) else None


def _read_records(path):
    """The records of a verification file, {} when it is absent, damaged, oversized or not a regular file."""
    raw = read_small_file(path, VERIFIED_BYTES)
    try:
        records = json.loads(raw.decode()) if raw is not None else {}
    except (ValueError, UnicodeDecodeError):
        return {}
    if not isinstance(records, dict):
        return {}
    return {name: r for name, r in records.items()
            if isinstance(r, list) and len(r) == 4 and all(type(v) is int for v in r[:3])  # noqa: E721
            and isinstance(r[3], str)}
