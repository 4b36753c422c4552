"""A persistent compilation cache, on by default for the CLI, the API and the service.

A one-map ``armata solve`` spends seconds compiling what the last call
compiled already; JAX's persistent cache keeps the compiled programs on disk
so that the next process loads them instead. JAX caches only programs that
took over a second to compile; here every program is cached, whatever its
compile time, since a call compiles many small ones.

Where the cache lives, first match wins:

1. ``JAX_COMPILATION_CACHE_DIR`` set in the environment: JAX's own setting is
   kept as it is (empty: no cache);
2. ``ARMATA_CACHE_DIR``: that folder; ``off`` (or empty) turns the cache off;
3. ``$XDG_CACHE_HOME/armata-jax/xla``, by default ``~/.cache/armata-jax/xla``.

:func:`enable` is idempotent and runs before the process compiles anything
(``armata``'s ``main``, the first :func:`armata_jax.solve`, ``armata serve``).
Its entries are XLA executables for this machine's CPU or GPU; delete the
folder to drop them. ``armata warm --sizes 5x40,8x72`` fills it ahead of time.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_DIR = "ARMATA_CACHE_DIR"
OFF = ("", "off", "0", "none", "false")

_STATE: dict[str, str | None] = {}


def default_dir() -> Path:
    """The cache folder when neither variable is set."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "armata-jax" / "xla"


def resolve() -> str | None:
    """The folder the cache would use (None: off), from the environment (module docstring)."""
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return os.environ["JAX_COMPILATION_CACHE_DIR"] or None
    if ENV_DIR in os.environ:
        value = os.environ[ENV_DIR].strip()
        return None if value.lower() in OFF else value
    return str(default_dir())


def enable(path: str | os.PathLike | None = None) -> str | None:
    """Turn the persistent cache on for this process: at ``path``, else where
    :func:`resolve` says. Returns the folder, or None if it is off. A later
    call changes nothing (JAX reads the setting when it first compiles)."""
    if "dir" in _STATE:
        return _STATE["dir"]
    import jax

    folder = os.fspath(path) if path is not None else resolve()
    if folder is not None and "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        try:
            Path(folder).mkdir(parents=True, exist_ok=True)
        except OSError:
            folder = None  # a read-only home: run without a cache rather than fail
    if folder is not None:
        jax.config.update("jax_compilation_cache_dir", folder)
        if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        if "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES" not in os.environ:
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    _STATE["dir"] = folder
    return folder


def current() -> str | None:
    """The folder :func:`enable` set (None: off or not enabled yet)."""
    return _STATE.get("dir")
