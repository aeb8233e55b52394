"""The one runner every study shares: whose folder a study may write (``claim_folder``: a
meta.json says which study wrote it, with which settings), the lock that keeps a second run out,
the task runner (``execute``: in this process, in local worker processes, or on a Dask client's
executor) and its progress bar (``run_tasks``), and the atomic writes and robust reads of the
files a run leaves. The studies (sweep, paper, noise, loop, adaptive) are one module each beside
it.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import json
import multiprocessing
import os
import platform
import sys
import threading
import time
from pathlib import Path

import numpy as np

from .._core import __version__

try:
    import fcntl
except ImportError:  # not POSIX: no lock (documented in docs/studies.md)
    fcntl = None  # type: ignore[assignment]


#: How often a worker process checks that the study that started it is still there.
PARENT_POLL_SECONDS = 0.5


def init_worker(parent: int | None = None):
    """One Rust and one BLAS thread per worker process: the processes fill the cores, and a
    loop step's small products thrash when each process also spreads over both (measured: a
    gain run 0.4 s alone, 4 s in each of two workers of two BLAS threads)."""
    os.environ.setdefault("RAYON_NUM_THREADS", "1")
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    # A worker outlives a parent killed with SIGKILL (no chance to shut the pool down): it
    # would be reparented and go on computing for nobody. It exits when its parent is not
    # the study's any more (the study's pid is passed: a parent killed while this worker
    # was still importing has already been replaced by the time it gets here).
    if parent is not None:
        threading.Thread(target=exit_with_parent, args=(parent,), daemon=True).start()


def exit_with_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_SECONDS)
    os._exit(1)


def write_atomically(path: Path, text: str) -> None:
    """Writes `text` to `path` through a temp file and a rename: a crash leaves the old
    file or the new one, never part of one."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def versions() -> dict:
    import scipy

    return {
        "wfrecon": __version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


class StudyError(ValueError):
    """A study that cannot start as asked (existing results, mismatched parameters, a
    folder in use, a corrupt meta.json, a screen too large)."""


class FolderLock:
    """An exclusive lock on OUT/.lock for the life of a run (released by the OS if the
    process dies), so that two runs cannot interleave rows in one results.csv."""

    def __init__(self, out: Path):
        self.path = out / ".lock"
        self.file = None

    def __enter__(self):
        self.file = open(self.path, "a+")
        if fcntl is not None:
            try:
                fcntl.flock(self.file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                self.file.seek(0)
                holder = self.file.read().strip() or "another process"
                self.file.close()
                raise StudyError(
                    f"{self.path.parent} is in use by another run ({holder}); wait for it or choose another --out"
                ) from None
        self.file.seek(0)
        self.file.truncate()
        self.file.write(f"pid {os.getpid()}")
        self.file.flush()
        return self

    def __exit__(self, *exc):
        self.file.close()  # closing releases the lock


def human_bytes(b: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if b < 1024 or unit == "PiB":
            return f"{b:.2f} {unit}" if unit != "B" else f"{int(b)} B"
        b /= 1024
    return f"{b:.2f} PiB"


def claim_folder(out: Path, study: str, settings: dict, outputs, resume: bool) -> None:
    """Checks that ``out`` is this study's to write, before anything is made or computed.

    The rule, for every study: a folder's meta.json says which study wrote it and with which
    settings. A folder holding a meta.json of another study, or of this one with other
    settings, is refused; one of this study and these settings is refused without ``resume``
    (it holds a run: complete it or choose another folder). A folder without a meta.json that
    holds any of the study's ``outputs`` (names or glob patterns: results.csv, summary.md, the
    figures) is refused with or without ``resume``: those files are someone else's.

    Parameters
    ----------
    out : pathlib.Path
        The output folder (need not exist).
    study : str
        The study's name ("paper", "loop", ...).
    settings : dict
        What makes a run of it (JSON values); compared with the folder's.
    outputs : sequence of str
        The files the study writes, as names or glob patterns relative to ``out``.
    resume : bool
        Whether the caller means to complete a run in ``out``.

    Raises
    ------
    StudyError
        A file where the folder should be, a folder that is not this study's, or one holding a
        run of it without ``resume``.
    """
    if out.exists() and not out.is_dir():
        raise StudyError(f"{out} is a file: expected a folder for the study's results")
    meta_path = out / "meta.json"
    if meta_path.exists() or meta_path.is_symlink():
        previous = read_meta(meta_path)
        owner, theirs = _owner(previous)
        if owner != study:
            raise StudyError(
                f"{out} holds the results of {'a ' + repr(owner) if owner else 'another'} study ({meta_path}), not "
                f"of {study!r}: choose another --out"
            )
        if theirs != _jsonable_tree(settings):
            raise StudyError(
                f"{meta_path}: made with other settings ({theirs}); resume with the same ones or use another --out"
            )
        if not resume:
            raise StudyError(f"{out} holds a run of this study: add --resume to complete it, or choose another --out")
        return
    if out.is_dir():
        present = sorted({p.name for pattern in outputs for p in out.glob(pattern)})
        if present:
            raise StudyError(
                f"{out / present[0]} exists and no meta.json says {study!r} wrote it"
                + (f" (nor {len(present) - 1} more of its files)" if len(present) > 1 else "")
                + ": it is kept; choose another --out"
            )


def _owner(meta: dict) -> tuple[str | None, object]:
    """(study, settings) of a meta.json (the sweeps' older files name them label and parameters)."""
    if "study" in meta:
        return meta.get("study"), meta.get("settings")
    parameters = meta.get("parameters")
    if isinstance(parameters, dict):
        return parameters.get("label"), parameters
    return None, None


def _jsonable_tree(value):
    """``value`` as json.loads(json.dumps(value)) gives it back (tuples as lists, inf as inf)."""
    return json.loads(json.dumps(value))


def start_folder(out: Path, study: str, settings: dict, outputs, resume: bool) -> None:
    """``claim_folder``, then the folder made and its meta.json written (study and settings)."""
    claim_folder(out, study, settings, outputs, resume)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"study": study, "settings": settings, "versions": versions(), "command": sys.argv}
    write_atomically(out / "meta.json", json.dumps(meta, indent=1) + "\n")


def read_meta(meta_path: Path) -> dict:
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise StudyError(f"{meta_path}: not a readable study description ({e}); remove it to start over") from None
    if not isinstance(meta, dict):
        raise StudyError(
            f"{meta_path}: not a study description (a JSON {type(meta).__name__}); remove it to start over"
        )
    return meta


def execute(function, tasks, workers, executor, *, local: bool | None = None):
    """The one task runner of every study: (task, function(*task)) for each task (a tuple of
    arguments) as they complete. In this process for one worker or one task (``local``), else in
    local processes (spawned, each with one Rust and one BLAS thread: ``init_worker``), or on
    ``executor`` (a dask client's, say).

    Parameters
    ----------
    function : callable
        A module-level function (the workers import it).
    tasks : list of tuple
        Its arguments, one tuple per call.
    workers : int or None
        Local worker processes (None: all cores).
    executor : concurrent.futures.Executor or None
        Where to run instead.
    local : bool, optional
        Run in this process (default: for one worker or one task without an executor).

    Yields
    ------
    tuple
        (task, result).
    """
    if not tasks:
        return
    if local is None:
        local = executor is None and (workers == 1 or len(tasks) == 1)
    if local and executor is None:
        for task in tasks:
            yield task, function(*task)
        return
    own = executor is None
    pool = executor or cf.ProcessPoolExecutor(
        max_workers=workers or os.cpu_count(),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=init_worker,
        initargs=(os.getpid(),),
    )
    try:
        futures = {pool.submit(function, *task): task for task in tasks}
        for future in cf.as_completed(futures):
            yield futures[future], future.result()
    finally:
        if own:
            pool.shutdown(wait=False, cancel_futures=True)


def run_tasks(function, tasks, *, total: int, done: int, label: str, progress: bool, unit: str, workers, executor):
    """``execute`` with the study's progress bar (``total`` tasks, ``done`` of them already on
    disk): what every report study's main loop is. Yields (task, result) as they complete."""
    bar = progress_bar(total, done, label, progress, unit=unit)
    try:
        for task, result in execute(function, tasks, workers, executor):
            yield task, result
            bar.update(1)
    finally:
        bar.close()


def read_csv_rows(path: Path) -> list[dict]:
    """The rows of a CSV file as dicts, whatever it holds: bytes that are not UTF-8 are
    replaced, NUL bytes and broken quoting end in fewer rows, never an exception; a missing
    file is no rows.

    Raises
    ------
    StudyError
        ``path`` is a folder (or another thing that is not a file).
    """
    if not path.exists():
        return []
    if not path.is_file():
        raise StudyError(f"{path} is not a file: expected the study's results (remove it or choose another --out)")
    text = path.read_bytes().decode("utf-8", errors="replace").replace("\x00", "")
    rows: list[dict] = []
    try:
        for row in csv.DictReader(text.splitlines()):
            rows.append(row)
    except csv.Error:
        pass
    return rows


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


def progress_bar(total, initial, label, enabled, unit="screen"):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=label, unit=unit, dynamic_ncols=True, file=sys.stderr)
