"""Compile the kernels of a run on two processes at once when numba's cache is empty.

A first run (``maprecog run``, any ``Recogniser``) spends most of its time
compiling some forty kernels one after another: numba compiles under a
process-wide lock, so a second thread cannot help, but a second process can.
It compiles the same kernels into the same on-disk cache (``cache=True``),
taking the next kernel of the list in turn with this one, and the run then
loads what it compiled. With a warm cache nothing is started.

The list (``kernel_signatures.SIGNATURES``) holds the signatures a run of each
laser model compiles, in the order to compile them; a kernel missing from it
still compiles on demand, as without this module.
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
import signal
from collections.abc import Callable
from dataclasses import dataclass

import numba
from numba.core import sigutils

from maprecog.kernel_signatures import SIGNATURES


@dataclass(frozen=True)
class CompileReport:
    """What ``compile_kernels`` did: whether the cache was cold, and the signatures
    compiled or loaded here and by the helper process."""

    cold: bool
    here: int
    helper: int
    stopped: bool = False  # a stop was requested before the list was done


def kernel_entries(laser_model_type: str) -> list[tuple[str, str, str]]:
    """(module, function, signature) of the kernels a run of this laser model compiles,
    in the order a cold start compiles them: the first (the cache probe, the first
    kernel a run calls), then the others longest compile first.

    Both processes take the next entry in this order, so the last ones are
    short and neither waits long for the other at the end. A kernel compiles
    its helpers with it; their own entries, later, find them done.
    """
    return [
        (module, function, signature)
        for models, module, function, signature in SIGNATURES
        if laser_model_type in models.split(",")
    ]


def _compile(entry: tuple[str, str, str]) -> bool:
    """Compile one signature or load it from the cache; True when it had to be compiled.

    An entry that no longer fits its kernel (a list older than the code) is
    skipped: the kernel then compiles when first called, as without the list.
    """
    module, function, signature = entry
    try:
        dispatcher = getattr(importlib.import_module(module), function)
        args, _ = sigutils.normalize_signature(signature)
        if args in dispatcher.overloads:
            return False
        misses = sum(dispatcher.stats.cache_misses.values())
        dispatcher.compile(args)
    except Exception:
        return False
    return sum(dispatcher.stats.cache_misses.values()) > misses


def _never_cached(entry: tuple[str, str, str]) -> bool:
    """True if numba's cache has no index file for this entry's kernel: nothing of it is cached.

    Then the helper can start at once instead of after this entry's compile
    (about a second: the helper's own start-up overlaps it). The index's place
    is numba's internal; if it cannot be found, the entry is compiled first, as
    when an index exists (an index may still lack this signature).
    """
    module, function, _ = entry
    try:
        dispatcher = getattr(importlib.import_module(module), function)
        return not os.path.exists(dispatcher._cache._cache_file._index_path)
    except Exception:
        return False


def _take_next(entries, cursor, lock, done) -> None:
    """The helper process: compile the next entry until none is left.

    Ctrl-C is the caller's to handle.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        with lock:
            if cursor.value >= len(entries):
                return
            index = cursor.value
            cursor.value += 1
        _compile(entries[index])
        with lock:
            done.value += 1


def compile_kernels(
    laser_model_type: str, processes: int = 0, stop_requested: Callable[[], bool] | None = None
) -> CompileReport:
    """Make the kernels of a run of this laser model ready, on two processes if the cache is cold.

    The first entry is compiled (or loaded) here; if it was not in the cache,
    the rest are compiled before this returns: with two processes (``processes``
    0: two if there are two CPUs), a helper process and this one take the next
    entry of :func:`kernel_entries` in turn. When the cache holds nothing of the
    first entry's kernel, the helper starts before it. With a warm cache, or
    numba's JIT disabled, nothing more is done and the kernels load when first
    called, as usual. ``stop_requested`` is asked before each entry: once it
    says yes, no entry is started (the helper ends the one it is on) and the
    report says ``stopped``.
    """
    requested = stop_requested or (lambda: False)
    entries = kernel_entries(laser_model_type)
    processes = processes or min(2, os.cpu_count() or 1)
    if numba.config.DISABLE_JIT or not entries:
        return CompileReport(False, 0, 0)
    first = 0  # the first entry this process takes
    if processes < 2 or not _never_cached(entries[0]):
        if not _compile(entries[0]):
            return CompileReport(False, 1, 0)
        first = 1
    if processes < 2:
        for here, entry in enumerate(entries[1:], start=1):
            if requested():
                return CompileReport(True, here, 0, stopped=True)
            _compile(entry)
        return CompileReport(True, len(entries), 0)
    if requested():
        return CompileReport(True, first, 0, stopped=True)
    context = multiprocessing.get_context("spawn")
    lock = context.Lock()
    cursor = context.Value("i", first, lock=False)
    done = context.Value("i", 0, lock=False)
    helper = context.Process(target=_take_next, args=(entries, cursor, lock, done), daemon=True)
    helper.start()
    here = first
    while True:
        with lock:
            stopped = requested()
            if stopped:
                cursor.value = len(entries)  # the helper takes nothing more
            if cursor.value >= len(entries):
                break
            index = cursor.value
            cursor.value += 1
        _compile(entries[index])
        here += 1
    helper.join()
    return CompileReport(True, here, done.value, stopped)
