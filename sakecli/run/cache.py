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
  artifact, the (inode, size, mtime, ctime) at which its checksum was last
  verified; while they are unchanged the artifact is not read and rehashed
  again (the datasets are read when a stage needs them).  Any change of the
  file means a full verification, as does ``sake run --verify``: an edit in
  place changes the ctime even where the size is kept and the mtime is set
  back (git's index keys on the ctime for the same reason).

Nothing here is trusted beyond what it can check: an entry that is not a
regular file in a real folder, or whose provenance names another hash, is
ignored; a damaged or foreign ``verified.json`` is ignored (everything is
verified) and never replaced.  Pruning removes only what the cache wrote: an
entry ``<stage>-<hash>.h5`` whose provenance names that stage and hash, and a
temporary file of its own (its name pattern and its marker); anything else in
the folder is left as it is.
"""

import contextlib
import json
import os
import re
import stat

from ..errors import SakeError
from ..io.hdf5 import read_provenance
from ..io.safety import MAGIC, TEMP_TAG, is_own_temp, is_regular_file, link_temp, open_temp, read_small_file

#: the cache folder inside a run folder
FOLDER = ".sake-cache"
#: entries kept per stage
KEEP = 3
#: the verification record in the cache folder, and the most bytes of it that are read
VERIFIED = "verified.json"
VERIFIED_BYTES = 1 << 16
#: the record of the (k, K) pair a run kept after the defaults failed the self-check
#: (:func:`sakecli.run.runner.recall`)
NEIGHBORS = "neighbors.json"
#: the name of an entry: the stage and its hash (at most its first 40 hex digits)
_ENTRY = re.compile(r"^([a-z_]+)-([0-9a-f]{1,40})\.h5$")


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
        if os.path.lexists(target) and not self._is_entry(target):
            return  # a file the cache did not write, under an entry's name: left as it is, not cached
        tmp = None
        try:
            tmp = link_temp(path, target)
            os.replace(tmp, target)
        except OSError:  # no hard links, a full disk, a read-only folder: no cache, nothing else changes
            if tmp is not None:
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
        tmp = None
        try:
            if not self._is_entry(entry, config_hash):
                return False
            tmp = link_temp(entry, path)
            os.replace(tmp, path)
            with contextlib.suppress(OSError):  # a read-only cache folder still restores
                os.utime(entry, follow_symlinks=False)  # most recently used
        except (OSError, SakeError):  # an unreadable entry is no entry
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.remove(tmp)
            return False
        return True

    @staticmethod
    def _is_entry(path, config_hash=None):
        """True for an entry the cache wrote: a regular file named ``<stage>-<hash>.h5`` whose provenance names
        that stage and hash (and ``config_hash``, when given)."""
        match = _ENTRY.match(os.path.basename(path))
        if match is None or not is_regular_file(path):
            return False
        try:
            prov = read_provenance(path)
        except SakeError:
            return False
        return (
            prov["stage"] == match.group(1)
            and prov["config_hash"][:40] == match.group(2)
            and (config_hash is None or prov["config_hash"] == config_hash)
        )

    def _prune(self, stage, keep):
        """Remove the stage's entries beyond the KEEP most recently used, and temporaries left by a killed run."""
        entries = []
        for name in os.listdir(self.folder):
            path = os.path.join(self.folder, name)
            if TEMP_TAG in name and (is_own_temp(self.folder, name) or _is_own_record_temp(self.folder, name)):
                with contextlib.suppress(OSError):  # left by a killed run (we hold the folder's lock)
                    os.remove(path)
            elif name.startswith(f"{stage}-") and path != keep and self._is_entry(path):
                entries.append((os.lstat(path).st_mtime_ns, path))
        entries.sort(reverse=True)
        for _, path in entries[KEEP - 1 :]:
            with contextlib.suppress(OSError):
                os.remove(path)

    # -- what was verified ---------------------------------------------------
    def verified(self, path):
        """The checksum ``path`` had when last verified, while it is unchanged since; else None."""
        record = self._records().get(os.path.basename(path))
        signature = _signature(path)
        if record is None or signature is None or list(record[:_SIGNATURE_FIELDS]) != list(signature):
            return None
        return record[_SIGNATURE_FIELDS]

    def record_verified(self, path, checksum):
        """Note that ``path`` (as it is now) has been verified to have ``checksum``."""
        signature = _signature(path)
        records = self._records()
        if signature is None or not self._usable(create=True):
            return
        records[os.path.basename(path)] = [*signature, checksum]
        self._write_record(VERIFIED, records)

    def _write_record(self, name, fields):
        """Write the record ``name`` of the cache folder atomically with the marker field; a file the cache
        did not write is left as it is (and nothing is remembered), as after a full disk or a read-only
        folder (nothing remembered, everything verified or searched again next time)."""
        target = os.path.join(self.folder, name)
        if os.path.lexists(target) and not _is_own_record(target):
            return
        tmp = None
        try:
            fd, tmp = open_temp(target)
            with open(fd, "w") as fh:
                json.dump({"_magic": MAGIC, **fields}, fh)
            if os.path.lexists(target) and not _is_own_record(target):  # nothing foreign appeared meanwhile
                return
            os.replace(tmp, target)
        except OSError:
            pass
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    if os.path.lexists(tmp):
                        os.remove(tmp)

    # -- the (k, K) pair a run kept -----------------------------------------------
    def neighbors(self):
        """The fields of the (k, K) record (:data:`NEIGHBORS`) when it is the cache's, else None."""
        if not self._usable():
            return None
        record = _parse(os.path.join(self.folder, NEIGHBORS))
        return record if record is not None and record.get("_magic") == MAGIC else None

    def remember_neighbors(self, fields):
        """Record the (k, K) pair a run kept (``fields``: what :func:`sakecli.run.runner.recall` checks)."""
        if self._usable(create=True):
            self._write_record(NEIGHBORS, fields)

    def forget_neighbors(self):
        """Remove the (k, K) record when it is the cache's."""
        path = os.path.join(self.folder, NEIGHBORS)
        if self._usable() and os.path.lexists(path) and _is_own_record(path):
            with contextlib.suppress(OSError):
                os.remove(path)

    def _records(self):
        if self._verified is None:
            self._verified = _read_records(os.path.join(self.folder, VERIFIED)) if self._usable() else {}
        return self._verified


#: the fields of a record: the signature (:func:`_signature`), then the checksum
_SIGNATURE_FIELDS = 4


def _signature(path):
    """(inode, size, mtime in ns, ctime in ns) of a regular file, or None.

    The ctime changes with every write and cannot be set back by the user
    (``touch`` and ``os.utime`` set only the access and modification times).
    """
    try:
        info = os.lstat(path)
    except OSError:
        return None
    return (info.st_ino, info.st_size, info.st_mtime_ns, info.st_ctime_ns) if stat.S_ISREG(info.st_mode) else None


def _valid_records(records):
    """The well-formed records of a parsed verification file (a signature of ints, a checksum)."""
    return {
        name: r
        for name, r in records.items()
        if isinstance(r, list)
        and len(r) == _SIGNATURE_FIELDS + 1
        and all(type(v) is int for v in r[:_SIGNATURE_FIELDS])  # exactly int: a bool is not a count
        and isinstance(r[_SIGNATURE_FIELDS], str)
    }


def _parse(path):
    """The JSON object of a regular file of at most VERIFIED_BYTES bytes, or None."""
    raw = read_small_file(path, VERIFIED_BYTES)
    try:
        value = json.loads(raw.decode()) if raw is not None else None
    except (ValueError, UnicodeDecodeError):
        return None
    return value if isinstance(value, dict) else None


def _is_own_record(path):
    """True for a verification file the cache wrote: its ``_magic`` field, or (written before the field) an
    object of nothing but well-formed records of the earlier (inode, size, mtime) signature."""
    records = _parse(path)
    if records is None:
        return False
    if records.get("_magic") == MAGIC:
        return True
    return bool(records) and all(
        isinstance(r, list) and len(r) == 4 and all(type(v) is int for v in r[:3]) and isinstance(r[3], str)
        for r in records.values()
    )


def _is_own_record_temp(folder, name):
    """True for a temporary record file of a killed run (its name and its ``_magic`` field)."""
    return (
        any(name.startswith(f".{record}{TEMP_TAG}") for record in (VERIFIED, NEIGHBORS))
        and (_parse(os.path.join(folder, name)) or {}).get("_magic") == MAGIC
    )


def _read_records(path):
    """The records of a verification file, {} when it is absent, damaged, oversized or not a regular file."""
    records = _parse(path)
    return {} if records is None else _valid_records(records)
