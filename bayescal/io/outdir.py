"""Writing output safely: atomic files, output folders as transactions, no input overwritten.

Three tools, used by every verb:

- :func:`atomic_path` writes one file under a hidden temporary name beside it
  and renames it into place, so a reader sees the old file or the new one,
  never half of one; the temporary file is removed on any error, Ctrl-C or
  SIGTERM.
- :class:`OutputFolder` makes a folder of outputs (``calibrate -o OUTDIR``)
  one transaction. The run's files are written into a staging folder inside
  ``OUTDIR`` (``.bayescal-staging``); on success the staging folder is renamed
  to ``.bayescal-commit`` (the commit point: one atomic rename), then its
  files are moved into place, the stale files of an older run (a
  ``posterior.nc`` when the new run is ``--method ls``, an old
  ``certificate.pdf``) are removed and the manifest ``.bayescal-run.json``
  (run id and files) is written. SIGINT and SIGTERM are held off while that
  last step runs; a SIGKILL in it leaves ``.bayescal-commit``, which the next
  reader or writer of the folder completes (:func:`settle`) before it looks at
  anything. So an interrupt at any moment leaves the old complete set or the
  new complete set. An interrupted run leaves no temporary file behind (a
  SIGKILL leaves the hidden staging folder, removed by the next writer). A
  lock (``fcntl.flock`` on the folder) refuses a second writer.
- :func:`check_outputs` refuses an output that is one of the inputs (by path,
  symlink or hard link: the same device and inode) or another output of the
  same command.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import secrets
import shutil
import signal
import threading

from bayescal.errors import InputError

__all__ = ["COMMIT", "MANIFEST", "RUN_FILES", "STAGING", "STALE_FILES", "OutputFolder",
           "atomic_path", "check_outputs", "read_manifest", "remove_temporaries", "same_file",
           "settle"]

#: The files a calibrate run writes into its folder.
RUN_FILES = ("calibration.json", "posterior.nc", "report.pdf")
#: Files derived from a run that a new run of the folder makes stale (removed on commit).
STALE_FILES = (*RUN_FILES, "certificate.pdf")
STAGING = ".bayescal-staging"
COMMIT = ".bayescal-commit"
MANIFEST = ".bayescal-run.json"
_TMP_PREFIX = ".bayescal-tmp-"


def _why(exc):
    return exc.strerror or str(exc)


# ------------------------------------------------------------ one file


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds.

    The temporary name is hidden (``.bayescal-tmp-NAME-XXXX``) and removed
    when the block raises anything (an error, ``KeyboardInterrupt``, the
    :class:`~bayescal.errors.Terminated` of SIGTERM).

    Raises
    ------
    InputError
        When the folder does not exist or cannot be written (exit status 2).
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    tmp = None
    try:
        # the name is chosen before the file exists, inside the try: an interrupt at any
        # moment (even between creating the file and using it) leaves nothing behind
        for _ in range(100):
            tmp = os.path.join(folder, f"{_TMP_PREFIX}{base}-{secrets.token_hex(4)}")
            _LIVE.add(tmp)
            try:   # mode 0666 less the umask, as any other output file
                os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
                break
            except FileExistsError:
                continue
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        raise InputError(f"cannot write: {_why(exc)}", path) from None
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.remove(tmp)
            _LIVE.discard(tmp)


#: Temporary files of :func:`atomic_path` not yet renamed or removed.
_LIVE = set()


def remove_temporaries():
    """Remove every temporary file of :func:`atomic_path` still on disk.

    The command line calls it on its way out: an interrupt that lands where a
    ``with atomic_path(...)`` block cannot run its own clean-up (inside the
    context manager's machinery) still leaves nothing behind.
    """
    for tmp in list(_LIVE):
        with contextlib.suppress(OSError):
            os.remove(tmp)
        _LIVE.discard(tmp)


def atomic_write_text(path, text):
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)


# ------------------------------------------------------------ inputs and outputs


def same_file(a, b):
    """True when paths ``a`` and ``b`` are one file (same path, symlink or hard link)."""
    a, b = os.fspath(a), os.fspath(b)
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def _expand(role, path):
    """A folder input stands for the run files in it."""
    path = os.fspath(path)
    if os.path.isdir(path):
        return [(f"{role}'s {name}", os.path.join(path, name)) for name in
                (*RUN_FILES, MANIFEST) if os.path.exists(os.path.join(path, name))]
    return [(role, path)]


def check_outputs(outputs, inputs):
    """Refuse an output that would overwrite an input or another output.

    Parameters
    ----------
    outputs : dict of str to path or None
        What each output is called (``"-o"``, ``"--truth"``) and its path; a
        folder output (``calibrate -o``) is given as ``("-o", path, "folder")``
        in a list instead, meaning the files :data:`STALE_FILES` in it.
    inputs : dict of str to path or None
        What each input is called and its path; a folder input means the run
        files in it. None values are ignored in both.

    Raises
    ------
    InputError
        Naming the output, the input and the path (exit status 2).
    """
    outs = []
    items = outputs.items() if isinstance(outputs, dict) else outputs
    for item in items:
        name, path, *kind = item
        if path is None:
            continue
        if kind and kind[0] == "folder":
            outs += [(f"{name}'s {f}", os.path.join(os.fspath(path), f)) for f in STALE_FILES]
        else:
            outs.append((name, os.fspath(path)))
    ins = []
    for name, path in inputs.items():
        if path is not None:
            ins += _expand(name, path)
    for oname, opath in outs:
        for iname, ipath in ins:
            if same_file(opath, ipath):
                raise InputError(f"refusing to overwrite the input {iname} ({ipath}) with "
                                 f"{oname}; choose another output", opath)
    for k, (a, pa) in enumerate(outs):
        for b, pb in outs[k + 1:]:
            if same_file(pa, pb):
                raise InputError(f"{a} and {b} name the same file; choose two different outputs",
                                 pa)


# ------------------------------------------------------------ output folders


def read_manifest(folder):
    """The manifest of a calibrate output folder (``{"run_id", "files"}``), or None."""
    p = os.path.join(os.fspath(folder), MANIFEST)
    try:
        with open(p, encoding="utf-8") as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise InputError(f"unreadable run manifest: {exc}", p) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("files"), list):
        raise InputError("the run manifest is not a bayescal manifest", p)
    return doc


@contextlib.contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM until the block ends (they are delivered afterwards)."""
    held = threading.current_thread() is threading.main_thread()
    sigs = {signal.SIGINT, signal.SIGTERM}
    if held:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        yield
    finally:
        if held:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _fsync_dir(folder):
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _roll_forward(folder):
    """Complete a commit: move the committed files in, drop stale ones, write the manifest."""
    commit = os.path.join(folder, COMMIT)
    try:
        with open(os.path.join(commit, MANIFEST), encoding="utf-8") as fh:
            doc = json.load(fh)
    except FileNotFoundError:  # killed after the manifest was moved in: nothing left to do
        shutil.rmtree(commit, ignore_errors=True)
        return
    for name in doc["files"]:
        src = os.path.join(commit, name)
        if os.path.lexists(src):
            os.replace(src, os.path.join(folder, name))
    for name in doc.get("removed", []):
        with contextlib.suppress(FileNotFoundError):
            os.remove(os.path.join(folder, name))
    os.replace(os.path.join(commit, MANIFEST), os.path.join(folder, MANIFEST))
    shutil.rmtree(commit, ignore_errors=True)
    _fsync_dir(folder)


def _lock(folder, wait=0.0):
    """An open descriptor of ``folder`` holding its exclusive lock, or None when it is taken."""
    fd = os.open(folder, os.O_RDONLY)
    import time

    deadline = time.monotonic() + wait
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd
        except BlockingIOError:
            if time.monotonic() >= deadline:
                os.close(fd)
                return None
            time.sleep(0.05)


def settle(folder, wait=10.0):
    """Complete a commit that a killed writer left in ``folder`` (before reading it).

    Cheap when there is nothing to do (one ``stat``). When a writer is
    committing right now, waits up to ``wait`` seconds for it.

    Raises
    ------
    InputError
        When the commit cannot be completed (a read-only folder).
    """
    folder = os.fspath(folder)
    if not os.path.isdir(os.path.join(folder, COMMIT)):
        return
    fd = _lock(folder, wait)
    if fd is None:
        raise InputError("another bayescal is writing this folder; try again when it is done",
                         folder)
    try:
        if os.path.isdir(os.path.join(folder, COMMIT)):
            with _signals_held():
                _roll_forward(folder)
    except OSError as exc:
        raise InputError(f"an interrupted run left {COMMIT} and it cannot be completed: "
                         f"{_why(exc)}", folder) from None
    finally:
        os.close(fd)


class OutputFolder:
    """A calibrate output folder written as one transaction (see the module notes).

    Use as a context manager::

        with OutputFolder("cal", run_id) as out:
            write_calibration(cal, out.path("calibration.json"))
            ...
        # committed here; on an exception nothing in "cal" has changed

    Parameters
    ----------
    folder : str or os.PathLike
        Created if missing.
    run_id : str, optional
        Written to the manifest; may be set (``out.run_id = ...``) before the commit.
    """

    def __init__(self, folder, run_id=None):
        self.folder = os.fspath(folder)
        self.run_id = run_id
        self.staging = os.path.join(self.folder, STAGING)
        self.files = []
        self._fd = None

    def __enter__(self):
        f = self.folder
        if os.path.exists(f) and not os.path.isdir(f):
            raise InputError("exists and is not a folder", f)
        try:
            os.makedirs(f, exist_ok=True)
            self._fd = _lock(f)
        except OSError as exc:
            raise InputError(f"cannot create or open the output folder: {_why(exc)}",
                             f) from None
        if self._fd is None:
            raise InputError("another bayescal is writing this folder (its lock is held); "
                             "wait for it to finish or choose another -o", f)
        try:
            if os.path.isdir(os.path.join(f, COMMIT)):
                with _signals_held():
                    _roll_forward(f)
            shutil.rmtree(self.staging, ignore_errors=True)  # abandoned by a SIGKILL
            for name in os.listdir(f):
                if name.startswith(_TMP_PREFIX):
                    with contextlib.suppress(OSError):
                        os.remove(os.path.join(f, name))
            os.mkdir(self.staging)
            probe = os.path.join(self.staging, ".probe")
            with open(probe, "w"):
                pass
            os.remove(probe)
        except OSError as exc:
            self._release()
            raise InputError(f"cannot write in the output folder: {_why(exc)}", f) from None
        return self

    def path(self, name):
        """Where to write the run's file ``name`` now (inside the staging folder)."""
        if os.path.basename(name) != name or name.startswith("."):
            raise ValueError(f"a run file is a plain name, got {name!r}")
        if name not in self.files:
            self.files.append(name)
        return os.path.join(self.staging, name)

    def final(self, name):
        """Where the run's file ``name`` will be after the commit."""
        return os.path.join(self.folder, name)

    def commit(self):
        """Swap the staged files in (atomic at the rename of the staging folder)."""
        f = self.folder
        files = [n for n in self.files if os.path.exists(os.path.join(self.staging, n))]
        old = read_manifest(f) or {"files": []}
        stale = set(STALE_FILES) | {str(x) for x in old["files"]
                                    if isinstance(x, str) and os.path.basename(x) == x}
        removed = sorted(n for n in stale - set(files) if os.path.lexists(os.path.join(f, n)))
        doc = {"format": "bayescal-run/1",
               "run_id": None if self.run_id is None else str(self.run_id), "files": files,
               "removed": removed}
        for n in files:
            with open(os.path.join(self.staging, n), "rb") as fh:
                os.fsync(fh.fileno())
        with open(os.path.join(self.staging, MANIFEST), "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        _fsync_dir(self.staging)
        with _signals_held():
            os.rename(self.staging, os.path.join(f, COMMIT))  # the commit point
            _fsync_dir(f)
            _roll_forward(f)

    def _release(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                try:
                    self.commit()
                except OSError as e:
                    if e.errno == errno.ENOSPC:
                        raise InputError("no space left on the device", self.folder) from None
                    raise InputError(f"cannot write: {_why(e)}", self.folder) from None
        finally:
            shutil.rmtree(self.staging, ignore_errors=True)
            self._release()
        return False
